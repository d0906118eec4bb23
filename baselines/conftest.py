"""The doctests collect every module here; those that exist for an extra import it at once and are left
out where it is not installed (their tests in ``tests/`` skip then too)."""

import importlib.util

collect_ignore = []
if importlib.util.find_spec("stable_baselines3") is None:  # the [rl] extra
    collect_ignore += ["sb3.py", "imitate.py", "train/sb3.py"]
if importlib.util.find_spec("ray") is None:  # the [ray] extra
    collect_ignore += ["train/rllib_models.py"]
if importlib.util.find_spec("jax") is None:  # the [jax] extra
    collect_ignore += ["bench/jax_engine.py"]
