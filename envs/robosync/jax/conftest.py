"""Without JAX (the core install) the doctests of this package are not collected."""

import importlib.util

collect_ignore_glob = [] if importlib.util.find_spec("jax") else ["*.py"]
