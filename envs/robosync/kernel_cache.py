"""Where numba caches the package's compiled kernels: one folder per state of the kernels' sources.

numba's own cache (``cache=True``) checks only the timestamp of the file that defines a kernel, not of
the files whose functions it calls: after an edit of ``agents/reference.py`` (or a ``git pull`` that
changes it), a kernel of ``agents/loop.py`` that calls ``controller_step`` is loaded from the cache
compiled against the old ``controller_step``, silently. So the kernels are cached in a folder named by
a hash of every source they may call (every ``.py`` file of ``envs`` and ``agents``, and the
``baselines`` modules that define kernels): any change there compiles afresh, in a folder of its own.

The folder is ``envs/__pycache__/numba-<hash>`` (``$NUMBA_CACHE_DIR/robosync-<hash>`` when that is
set); where it cannot be written, numba falls back to its own locations. An old state's folder
(about 16 MB) is not removed: ``rm -rf envs/__pycache__/numba-*`` clears them all. This module is
imported before any kernel is defined (first in ``envs.robosync``, ``agents`` and ``baselines``).

A compile is a cache miss, so it happens once per install (and after an edit of the sources): the
``robosync`` command turns on :func:`compile_notices`, which prints :data:`NOTICE` on stderr at the first
compile of the command (in this process or a worker it spawned), and :func:`compile_seconds` tells a
progress line how much of its time went to compiling.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numba
from numba.core import event

ROOT = Path(__file__).resolve().parents[2]
"""the folder that holds the ``envs``, ``agents`` and ``baselines`` packages"""


def kernel_sources(root: Path = ROOT) -> list[Path]:
    """The files whose contents name the cache folder, in a fixed order."""
    files = [p for package in ("envs", "agents") for p in (root / package).rglob("*.py")]
    files += [p for p in (root / "baselines").rglob("*.py") if "njit" in p.read_text(encoding="utf-8")]
    return sorted(files)


def sources_hash(root: Path = ROOT) -> str:
    """sha256 (16 hex digits) of the kernel sources' relative paths and bytes."""
    digest = hashlib.sha256()
    for path in kernel_sources(root):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def cache_folder(root: Path = ROOT) -> Path:
    """This state's cache folder (module docstring)."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user) / f"robosync-{sources_hash(root)}"
    return root / "envs" / "__pycache__" / f"numba-{sources_hash(root)}"


numba.config.CACHE_DIR = str(cache_folder())


# --- saying so when a compile starts -------------------------------------------------------------
COMPILE_SECONDS = 60
"""about how long a command's first run compiles on a 2-core machine: ``robosync reference`` from an empty
cache took 47 s before its first step on an idle one, and 74 s of CPU (user + system) in all on a loaded one"""
NOTICE = f"compiling kernels (once per install, about {COMPILE_SECONDS} s)"
NOTICE_ENV = "ROBOSYNC_COMPILE_NOTICE"
"""set by :func:`compile_notices` to a path: the first process to create that file says :data:`NOTICE`"""


PACKAGES = ("envs", "agents", "baselines")
"""the packages whose kernels are cached here"""


class CompileWatch(event.Listener):
    """numba's ``numba:compile`` events (one per cache miss, not per cache load): the seconds spent
    compiling in this process, outermost compiles only, and :data:`NOTICE` at the first compile of one
    of the package's kernels (numba's own helpers, e.g. of ``numba.typed.List``, are never cached: they
    compile in every process, in a second or two, and say nothing)."""

    def __init__(self):
        self.depth, self.seconds, self.started = 0, 0.0, 0.0

    def on_start(self, event) -> None:
        if self.depth == 0:
            self.started = time.perf_counter()
        module = getattr(getattr(event.data.get("dispatcher"), "py_func", None), "__module__", None) or ""
        if module.partition(".")[0] in PACKAGES:
            _announce()
        self.depth += 1

    def on_end(self, event) -> None:
        self.depth -= 1
        if self.depth == 0:
            self.seconds += time.perf_counter() - self.started


WATCH = CompileWatch()
event.register("numba:compile", WATCH)


def compile_seconds() -> float:
    """Seconds this process has spent compiling kernels so far (a compile in progress included)."""
    return WATCH.seconds + (time.perf_counter() - WATCH.started if WATCH.depth else 0.0)


def _announce() -> None:
    said = os.environ.get(NOTICE_ENV)
    if not said:
        return
    try:
        os.close(os.open(said, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:  # another process of the same command (a worker) said it
        return
    except OSError:  # the folder is gone or unwritable: say it here rather than not at all
        pass
    print(NOTICE, file=sys.stderr, flush=True)


@contextlib.contextmanager
def compile_notices():
    """Within the block, the first kernel compile of this process or of any process it starts (they
    inherit :data:`NOTICE_ENV`) prints :data:`NOTICE` on stderr, once."""
    previous = os.environ.get(NOTICE_ENV)
    folder = tempfile.mkdtemp(prefix="robosync-compile-")
    os.environ[NOTICE_ENV] = os.path.join(folder, "said")
    try:
        yield
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        if previous is None:
            os.environ.pop(NOTICE_ENV, None)
        else:
            os.environ[NOTICE_ENV] = previous
