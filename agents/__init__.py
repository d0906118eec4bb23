"""The policies: the paper's controller, the tuned and learned ones and the baselines."""

import envs.robosync.kernel_cache  # noqa: F401 - before any kernel here is defined (its docstring says why)
