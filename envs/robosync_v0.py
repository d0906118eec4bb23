"""robosync v0 for PettingZoo: ``parallel_env``, ``env`` (AEC) and ``raw_env``."""

from pettingzoo.utils.conversions import parallel_to_aec

from envs.robosync.parallel import RoboSyncParallelEnv

raw_env = RoboSyncParallelEnv
parallel_env = RoboSyncParallelEnv


def env(scenario="paper", render_mode=None, **kwargs):
    """The AEC form (agents act in turn, the step is applied when all have acted)."""
    return parallel_to_aec(RoboSyncParallelEnv(scenario, render_mode=render_mode, **kwargs))


__all__ = ["env", "parallel_env", "raw_env"]
