"""Collection rules of the whole tree: the pages' doctests (docs/*.md) run with the project's test extra;
docs/envs.md's batched-envs example builds an SB3 ``VecEnv``, so that page is left out where the [rl]
extra is not installed (the tests that need it skip then too)."""

import importlib.util

collect_ignore = []
if importlib.util.find_spec("stable_baselines3") is None:  # the [rl] extra
    collect_ignore += ["docs/envs.md"]
