"""Ray for robosync's jobs: connect to a cluster (or start a local one) and map tasks over it; and
:func:`local_unordered`, the same map over a local process pool.

Needs the ``[ray]`` extra (``pip install -e '.[ray]'``); Ray is imported only when a job asks for it,
so the core install stays free of it. ``address`` is what ``--ray`` was given:

* ``None`` (``--ray`` alone): ``RAY_ADDRESS`` if it is set, else a new local Ray on this machine;
* ``"auto"``: the cluster that ``ray start`` runs on this machine;
* ``"local"``: a new local Ray, whatever ``RAY_ADDRESS`` says;
* ``"host:port"`` or ``"ray://host:10001"``: that cluster's head.

A local Ray is started with ``num_cpus`` CPUs (default: all cores); a running cluster keeps its own.

**Worker death.** A task whose worker process dies (killed, out of memory, its node lost) is run
again, up to ``MAX_RETRIES`` times, on any worker; episodes are deterministic in their seed, so a
retried task returns what the first try would have. A task that dies on every try is reported by
:func:`map_unordered` as a :class:`TaskLost` result, which the caller records as failed: nothing is
silently dropped. A Python exception inside a task is not retried (it would raise again).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from agents.loop import one_thread_each

MAX_RETRIES = 3
"""how many times a task is run again after its worker died"""

INSTALL = "pip install -e '.[ray]' (in a clone), or pip install 'robosync[ray]'"


def require_ray():
    """The ``ray`` module; ImportError naming the ``[ray]`` extra when it is not installed."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"this needs Ray, which is not installed; install the [ray] extra: {INSTALL}",
                          name="ray") from exc  # fmt: skip
    return ray


def connect(address: str | None = None, num_cpus: int | None = None):
    """``ray`` connected as the module docstring says (a second call re-uses the connection)."""
    ray = require_ray()
    if ray.is_initialized():
        return ray
    local = address == "local" or (address is None and not os.environ.get("RAY_ADDRESS"))
    if num_cpus is not None and num_cpus < 1:
        raise ValueError(f"a local Ray needs num_cpus >= 1, got {num_cpus}")
    kwargs = {"num_cpus": num_cpus} if local and num_cpus else {}
    try:
        ray.init(address="local" if local else address, log_to_driver=False, **kwargs)
    except ConnectionError as exc:
        where = address or os.environ.get("RAY_ADDRESS")
        raise ValueError(f"cannot reach the Ray cluster at {where!r} ({exc}); start one with `ray start --head`, "
                         "or give --ray without an address for a local Ray") from exc  # fmt: skip
    return ray


class TaskLost:
    """A task whose worker died on every try: ``error`` says how."""

    def __init__(self, error: str):
        self.error = error


def _in_driver_paths(paths: list[str], fn: Callable, args: tuple):
    """Run ``fn(*args)`` with the driver's import paths that exist here first on ``sys.path`` (so a
    ``module:factory`` policy in the driver's working folder imports on a local Ray's workers)."""
    for p in reversed(paths):
        if p not in sys.path and os.path.isdir(p):
            sys.path.insert(0, p)
    return fn(*args)


def map_unordered(fn: Callable, calls: Iterable[tuple], max_retries: int | None = None) -> Iterator[tuple]:
    """Yield ``(args, fn(*args))`` for each argument tuple of ``calls`` as its Ray task finishes (in any
    order), or ``(args, TaskLost)`` for a task whose worker died ``max_retries + 1`` times (default
    :data:`MAX_RETRIES`). ``fn`` must be importable on the workers (a module-level function of an
    installed module). Call :func:`connect` first. An exception raised by ``fn`` is raised here."""
    ray = require_ray()
    max_retries = MAX_RETRIES if max_retries is None else max_retries
    remote = ray.remote(_in_driver_paths).options(max_retries=max_retries, retry_exceptions=False)
    paths = [os.getcwd(), *(p for p in sys.path if p)]
    pending = {remote.remote(paths, fn, args): args for args in calls}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                args = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.OutOfMemoryError) as exc:  # fmt: skip
                    result = TaskLost(f"its Ray worker died {max_retries + 1} times: {type(exc).__name__}")
                yield args, result
    finally:
        for ref in pending:  # an interrupted driver stops what it no longer waits for
            ray.cancel(ref)


def default_workers() -> int:
    """The processes a local map uses by default: the cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def local_unordered(fn: Callable, calls: list[tuple], workers: int) -> Iterator:
    """Yield the items of each ``fn(*call)`` (a list) as its call finishes: in order, in this process,
    when ``workers`` is 1 or there is one call; else over ``workers`` spawned processes of one thread
    each (``agents.loop.one_thread_each``; spawn: no fork of a process holding tqdm's thread)."""
    if workers <= 1 or len(calls) <= 1:
        for call in calls:
            yield from fn(*call)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(calls)), mp_context=ctx, **one_thread_each())
    try:
        pending = {pool.submit(fn, *call) for call in calls}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield from fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
