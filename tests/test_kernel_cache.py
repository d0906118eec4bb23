"""The kernels' cache folder follows their sources (``envs.robosync.kernel_cache``): numba's own check
sees only the file that defines a kernel, not the ones whose functions it calls."""

import importlib
import pkgutil
import shutil
from pathlib import Path

from numba.core.dispatcher import Dispatcher

from envs.robosync import kernel_cache


def _copy_tree(tmp_path):
    for package in ("envs", "agents", "baselines"):
        shutil.copytree(kernel_cache.ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _modules():
    """Every module of the three packages that imports here (the extras' modules may not)."""
    for package in ("envs", "agents", "baselines"):
        yield importlib.import_module(package)
        for info in pkgutil.walk_packages([str(kernel_cache.ROOT / package)], prefix=f"{package}."):
            try:
                yield importlib.import_module(info.name)
            except ImportError:  # an extra that is not installed (ray)
                continue


def test_every_cached_kernel_writes_to_the_folder_of_its_sources():
    """numba fixes a kernel's cache folder when the kernel is defined: a module that defined one before
    ``kernel_cache`` set the folder would cache it beside its source, where an edit of a module it calls
    goes unseen. Asks numba itself where each kernel of the packages caches, without compiling any."""
    folder = kernel_cache.cache_folder().resolve()
    kernels = {id(k): k for m in _modules() for k in vars(m).values() if isinstance(k, Dispatcher)}
    cached = [k for k in kernels.values() if k._cache.cache_path is not None]  # NullCache: cache=False
    assert len(cached) > 20, f"only {len(cached)} cached kernels found"  # the physics, observer, controllers, ...
    elsewhere = [k.py_func.__qualname__ for k in cached if folder not in Path(k._cache.cache_path).resolve().parents]
    assert not elsewhere, f"kernels cached outside {folder}: {elsewhere}"
    assert folder.name.endswith(kernel_cache.sources_hash())


def test_an_edit_of_a_called_module_moves_the_cache_and_one_of_a_job_does_not(tmp_path):
    root = _copy_tree(tmp_path)
    before = kernel_cache.sources_hash(root)
    assert before == kernel_cache.sources_hash()  # the copy is today's sources
    cli = root / "baselines" / "cli.py"  # a job's module: no kernel
    cli.write_text(cli.read_text() + "\n# an edit\n")
    assert kernel_cache.sources_hash(root) == before
    reference = root / "agents" / "reference.py"  # controller_step, which agents/loop.py's kernels call
    reference.write_text(reference.read_text() + "\n# an edit\n")
    edited = kernel_cache.sources_hash(root)
    assert edited != before
    rollout = root / "baselines" / "protocol" / "rollout.py"  # a baselines module with a kernel
    rollout.write_text(rollout.read_text() + "\n# an edit\n")
    assert kernel_cache.sources_hash(root) not in (before, edited)


def test_a_user_cache_dir_is_kept_with_a_folder_per_state_inside(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernel_cache.cache_folder() == tmp_path / f"robosync-{kernel_cache.sources_hash()}"
