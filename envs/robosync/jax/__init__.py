"""The robosync arms in JAX: jit- and vmap-ready pure functions, for throughput and accelerators.

An optional engine beside the numba world (which stays the leaderboard's bit-exact one): it needs
``pip install -e '.[jax]'`` in a clone (CPU) or JAX's CUDA build (``docs/jax.md``); the core install has no JAX.

* :mod:`envs.robosync.jax.world`: ``make_params``, ``reset(key, params) -> state``, ``step(state, action)
  -> (state, obs, reward, done)``, their batched forms, and ``states_from_seeds`` (the numba world's episodes);
* :mod:`envs.robosync.jax.reference`: the paper's controller (observer, eqs. 6, 14, 15) and the
  closed loop of N envs in one ``jax.lax.scan``;
* :mod:`envs.robosync.jax.vector`: the Gymnasium vector env ``gymnasium.make_vec("envs:RoboSyncJax-v0", N)``;
* :mod:`envs.robosync.jax.plant`: eqs. (1)-(2), RK4.
"""
