"""The kernels' cache folder follows their sources (``envs.robosync.kernel_cache``): numba's own check
sees only the file that defines a kernel, not the ones whose functions it calls."""

import shutil

import numba

from envs.robosync import kernel_cache


def _copy_tree(tmp_path):
    for package in ("envs", "agents", "baselines"):
        shutil.copytree(kernel_cache.ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_the_kernels_are_cached_in_the_folder_of_their_sources():
    assert numba.config.CACHE_DIR == str(kernel_cache.cache_folder())
    assert numba.config.CACHE_DIR.endswith(kernel_cache.sources_hash())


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
