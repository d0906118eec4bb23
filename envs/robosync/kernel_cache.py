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
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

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
