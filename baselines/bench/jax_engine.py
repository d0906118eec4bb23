"""``robosync bench --jax``: the JAX engine (``envs.robosync.jax``, the ``[jax]`` extra) beside the numba batched env
and VMAS at the same ``N``, and the rates of the plant's elementary functions. Imported only by ``--jax``; call
:func:`baselines.bench.cases.host_devices` before this module imports JAX."""

from __future__ import annotations

import functools
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numba
import numpy as np
from tqdm import tqdm

from baselines.bench.cases import LONG, batched_rate, vmas_rate
from envs.robosync.jax import world as jw
from envs.robosync.jax.fastmath import sincos

JAX_SIZES = (1024, 8192, 65536)
JAX_SCAN = 10
"""control steps per jitted call of the JAX cases (one ``lax.scan``): the figure is the engine's, not
Python's per-call dispatch"""
PLATFORMS = ("cpu", "gpu")
MIN_SECONDS = 0.5
"""the shortest timing of a JAX case: a GPU runs the budget's few calls in milliseconds, and one call then
measures the launch, not the engine"""


def _jax_engine(n_envs: int, dtype: str, devices, budget: int) -> float:
    """Env steps/s of the JAX world (``nominal``, random torques, ``JAX_SCAN`` steps per call) on ``devices``,
    the batch split evenly over them (one device: all on it). Each device runs the one-device program on its share
    of the envs, dispatched asynchronously and waited for together: the envs are independent, and the batch
    sharded under one ``jit`` made XLA's partitioner exchange data between the devices inside every step
    (all-to-alls, collective permutes and all-reduces in the compiled program), which under load once stopped a
    run (a collective's 40 s timeout, jaxlib 0.11.2 on 2 CPU cores); ``jax.shard_map`` of the scan crashed
    jaxlib 0.11.2's CPU compiler."""
    with jax.enable_x64(dtype == "float64"), jax.default_device(devices[0]):
        params = jw.make_params("nominal", dtype, duration=LONG)
        states = jw.reset_batch(jax.random.split(jax.random.key(0), n_envs), params)
        actions = jax.random.uniform(jax.random.key(1), (8, n_envs, 4, 2), params.float, -1.0, 1.0)
        shares = np.array_split(np.arange(n_envs), len(devices))
        parts = [jax.device_put((jax.tree.map(lambda a, e=e: a[e], states), actions[:, e]), d)
                 for e, d in zip(shares, devices)]  # fmt: skip
        run = _jax_scan()

        def timed(parts, calls: int):
            """``calls`` scans on every device (each device's queue: they run side by side), and their seconds."""
            start = time.perf_counter()
            for _ in range(calls):
                parts = [(run(s, a), a) for s, a in parts]
            jax.block_until_ready([s.q for s, _ in parts])
            return parts, time.perf_counter() - start

        parts, _ = timed(parts, 1)  # compile (once per device)
        parts, seconds = timed(parts, 1)
        calls = max(1, budget // (JAX_SCAN * n_envs), math.ceil(MIN_SECONDS / seconds))
        parts, seconds = timed(parts, calls)
        return calls * JAX_SCAN / seconds


@functools.cache
def _jax_scan():
    """The jitted ``JAX_SCAN``-step scan (one function, so that its compilations are cached per shape, dtype and
    device)."""

    @jax.jit
    def run(states, actions):
        def body(s, k):
            return jax.vmap(jw.step)(s, actions[k % 8])[0], None

        return jax.lax.scan(body, states, jax.numpy.arange(JAX_SCAN))[0]

    return run


def function_rates(n: int = 8192 * 4, repeats: int = 200) -> dict:
    """Elements/s of XLA's ``sin``, ``tanh``, the plant's ``fastmath.sincos`` (both) and one multiply-add over
    an array of ``n`` (jitted, 10 applications per call), float32 and float64, on JAX's default device."""
    cases = {"jnp.sin": jnp.sin, "fastmath.sincos (sin and cos)": lambda y: sum(sincos(y)), "jnp.tanh": jnp.tanh,
             "multiply-add": lambda y: 0.999 * y + 0.001}  # fmt: skip
    out = {}
    for dtype in ("float32", "float64"):
        with jax.enable_x64(dtype == "float64"):
            x = jnp.asarray(np.random.default_rng(0).uniform(-3.0, 3.0, n), dtype)
            for name, f in cases.items():
                run = jax.jit(lambda x, f=f: jax.lax.fori_loop(0, 10, lambda _, y: f(y) + x, x))
                jax.block_until_ready(run(x))
                start = time.perf_counter()
                for _ in range(repeats):
                    last = run(x)
                jax.block_until_ready(last)
                out[f"{name}, {dtype}"] = repeats * 10 * n / (time.perf_counter() - start)
    return out


def jax_devices(platforms=PLATFORMS) -> list[tuple[str, list]]:
    """The device sets of the JAX cases, labelled: ``"cpu"``, one CPU device and (where JAX has several, see
    :func:`baselines.bench.cases.host_devices`) all of them; ``"gpu"``, the first GPU where JAX sees one."""
    unknown = set(platforms) - set(PLATFORMS)
    if unknown or not platforms:
        raise ValueError(f"JAX platforms must be some of {', '.join(PLATFORMS)}, got {', '.join(platforms) or 'none'}")
    devices = []
    if "cpu" in platforms:
        cpus = jax.devices("cpu")
        devices.append(("CPU, 1 device", cpus[:1]))
        if len(cpus) > 1:
            devices.append((f"CPU, {len(cpus)} devices", cpus))
    if "gpu" in platforms:
        try:
            devices.append(("GPU", jax.devices("gpu")[:1]))
        except RuntimeError:
            pass  # no GPU backend: the CPU's rows alone, where asked for
    if not devices:
        raise ValueError(f"JAX sees no GPU (its devices: {', '.join(map(str, jax.devices()))}); install JAX's CUDA "
                         "build (docs/jax.md) or measure the CPU")  # fmt: skip
    return devices


def _timed(rows: dict, errors: dict, key: str, robots: int, rate, *args) -> None:
    """Append ``robots`` times ``rate(*args)`` (env steps/s) to ``rows[key]`` and print it at once (to stderr: a
    run cut short keeps what it measured); a case that fails (out of memory at a large ``N``, a missing package)
    is kept in ``errors`` with its message and the other cases go on."""
    try:
        value = rate(*args)
    except Exception as e:  # noqa: BLE001 - reported in the result, not swallowed
        errors[key] = f"{type(e).__name__}: {e}"[:500]
        tqdm.write(f"{key}: failed, {errors[key]}", file=sys.stderr)
        return
    if value is not None:
        value *= robots
        rows.setdefault(key, []).append(value)
        tqdm.write(f"{key}: {value:.4g}", file=sys.stderr)


def _vmas_cuda() -> bool:
    """Whether VMAS can run on a CUDA device here (vmas and a CUDA build of torch)."""
    try:
        import torch
        import vmas  # noqa: F401
    except ImportError:
        return False
    return torch.cuda.is_available()


def jax_measure(steps: int = 20_000, rounds: int = 3, vmas: bool = True, sizes=JAX_SIZES, platforms=PLATFORMS) -> dict:
    """Robot-steps/s (median of ``rounds`` interleaved rounds) of the JAX engine beside the numba batched env
    and VMAS at each ``N`` of ``sizes``, on :func:`jax_devices` of ``platforms`` (a GPU's rows only where JAX
    sees one; VMAS on CUDA too where torch sees one); then :func:`function_rates` on JAX's default device.
    ``errors`` names the cases that failed and why."""
    if not sizes or min(sizes) < 1:
        raise ValueError(f"the JAX sizes must be env counts >= 1, got {list(sizes)}")
    devices = jax_devices(platforms)
    rng = np.random.default_rng(0)
    budget = steps * 40  # env steps of 4 robots per case and round (the default: 8e5, a few seconds)
    use_vmas = vmas and vmas_rate(2, 64) is not None
    vmas_cpu = use_vmas and "cpu" in platforms
    vmas_cuda = use_vmas and any(label == "GPU" for label, _ in devices) and _vmas_cuda()
    rows: dict[str, list[float]] = {}
    errors: dict[str, str] = {}
    for _ in tqdm(range(rounds), desc="bench --jax rounds", unit="round"):
        for n in sizes:
            calls = max(3, budget // n)
            for label, devs in devices:  # first: a run cut short has these
                for dtype in ("float32", "float64"):
                    _timed(rows, errors, f"JAX {label} {dtype}, N={n}", 4 * n, _jax_engine, n, dtype, devs, budget)
            _timed(rows, errors, f"numba batched env, N={n}", 4 * n, batched_rate, n, calls, rng)
            if vmas_cpu:
                _timed(rows, errors, f"VMAS transport (agent-steps), N={n}", 4 * n, vmas_rate, calls, n)
            if vmas_cuda:
                _timed(rows, errors, f"VMAS transport CUDA (agent-steps), N={n}", 4 * n, vmas_rate, calls, n, "cuda")
    size_of = lambda k: int(k.rsplit("N=", 1)[1])  # noqa: E731
    order = sorted(rows, key=lambda k: (size_of(k), not k.startswith("numba")))  # stable: the numba row first at an N
    med = {k: float(np.median(rows[k])) for k in order}
    ratios = {k: v / med[f"numba batched env, N={size_of(k)}"] for k, v in med.items()
              if not k.startswith("numba") and f"numba batched env, N={size_of(k)}" in med}  # fmt: skip
    try:
        rates = function_rates()
    except Exception as e:  # noqa: BLE001 - reported in the result
        rates, errors["function rates"] = {}, f"{type(e).__name__}: {e}"[:500]
    return {"robot_steps_per_s": med, "x_numba": ratios, "rounds": rounds, "numba_threads": numba.get_num_threads(),
            "jax": jax.__version__, "devices": list(dict.fromkeys(str(d) for _, ds in devices for d in ds)),
            "device_kinds": sorted({d.device_kind for _, ds in devices for d in ds}), "scan_steps": JAX_SCAN,
            "sizes": list(sizes), "xla_flags": os.environ.get("XLA_FLAGS", ""), "function_rates": rates,
            "errors": errors}  # fmt: skip
