"""The jobs (reference, evaluate, leaderboard, tune, train, render, bench) and the evaluation protocol."""

import envs.robosync.kernel_cache  # noqa: F401 - before any kernel here is defined (its docstring says why)
