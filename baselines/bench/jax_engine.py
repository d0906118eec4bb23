"""``robosync bench --jax``: the JAX engine (``envs.robosync.jax``, the ``[jax]`` extra) beside the numba batched env
and VMAS at the same ``N``, and the rates of the plant's elementary functions. Imported only by ``--jax``; call
:func:`baselines.bench.cases.host_devices` before this module imports JAX."""

from __future__ import annotations

import functools
import os
import time

import jax
import jax.numpy as jnp
import numba
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from baselines.bench.cases import LONG, batched_rate, vmas_rate
from envs.robosync.jax import world as jw
from envs.robosync.jax.fastmath import sincos

JAX_SIZES = (1024, 8192, 65536)
JAX_SCAN = 10
"""control steps per jitted call of the JAX cases (one ``lax.scan``): the figure is the engine's, not
Python's per-call dispatch"""


def _jax_engine(n_envs: int, dtype: str, devices, budget: int) -> float:
    """Env steps/s of the JAX world (``nominal``, random torques, ``JAX_SCAN`` steps per call) on ``devices``,
    the batch split evenly over them (one device: all on it)."""
    with jax.enable_x64(dtype == "float64"), jax.default_device(devices[0]):
        params = jw.make_params("nominal", dtype, duration=LONG)
        states = jw.reset_batch(jax.random.split(jax.random.key(0), n_envs), params)
        actions = jax.random.uniform(jax.random.key(1), (8, n_envs, 4, 2), params.float, -1.0, 1.0)
        if len(devices) > 1:
            mesh = Mesh(np.array(devices), ("env",))
            states = jax.device_put(states, NamedSharding(mesh, PartitionSpec("env")))
            actions = jax.device_put(actions, NamedSharding(mesh, PartitionSpec(None, "env")))
        run = _jax_scan()
        for _ in range(2):  # compile: a second time where the first call's output sharding differs from its input's
            states = run(states, actions)
        jax.block_until_ready(states.q)
        calls = max(1, budget // (JAX_SCAN * n_envs))
        start = time.perf_counter()
        for _ in range(calls):
            states = run(states, actions)
        jax.block_until_ready(states.q)
        return calls * JAX_SCAN / (time.perf_counter() - start)


@functools.cache
def _jax_scan():
    """The jitted ``JAX_SCAN``-step scan (one function, so that its compilations are cached per shape and dtype)."""

    @jax.jit
    def run(states, actions):
        def body(s, k):
            return jax.vmap(jw.step)(s, actions[k % 8])[0], None

        return jax.lax.scan(body, states, jax.numpy.arange(JAX_SCAN))[0]

    return run


def function_rates(n: int = 8192 * 4, repeats: int = 200) -> dict:
    """Elements/s of XLA's ``sin``, ``tanh``, the plant's ``fastmath.sincos`` (both) and one multiply-add over
    an array of ``n`` (jitted, 10 applications per call), float32 and float64, on JAX's default device."""
    cases = {"jnp.sin": jnp.sin, "fastmath.sincos (sin and cos)": lambda y: sum(sincos(y)), "jnp.tanh": jnp.tanh,
             "multiply-add": lambda y: 0.999 * y + 0.001}  # fmt: skip
    out = {}
    for dtype in ("float32", "float64"):
        with jax.enable_x64(dtype == "float64"):
            x = jnp.asarray(np.random.default_rng(0).uniform(-3.0, 3.0, n), dtype)
            for name, f in cases.items():
                run = jax.jit(lambda x, f=f: jax.lax.fori_loop(0, 10, lambda _, y: f(y) + x, x))
                jax.block_until_ready(run(x))
                start = time.perf_counter()
                for _ in range(repeats):
                    last = run(x)
                jax.block_until_ready(last)
                out[f"{name}, {dtype}"] = repeats * 10 * n / (time.perf_counter() - start)
    return out


def jax_measure(steps: int = 20_000, rounds: int = 3, vmas: bool = True, sizes=JAX_SIZES) -> dict:
    """Robot-steps/s (median of ``rounds`` interleaved rounds) of the JAX engine beside the numba batched env
    and VMAS at each ``N`` of ``sizes``: on one CPU device and with the batch split over one CPU device per
    numba thread (the devices :func:`baselines.bench.cases.host_devices` asked for), and on a GPU when JAX sees one;
    then :func:`function_rates`."""
    cpus = jax.devices("cpu")
    devices = [("CPU, 1 device", cpus[:1])]
    if len(cpus) > 1:
        devices.append((f"CPU, {len(cpus)} devices", cpus))
    try:
        devices.append(("GPU", jax.devices("gpu")[:1]))
    except RuntimeError:
        pass  # no GPU backend: the CPU only
    rng = np.random.default_rng(0)
    budget = steps * 40  # env steps of 4 robots per case and round (the default: 8e5, a few seconds)
    use_vmas = vmas and vmas_rate(2, 64) is not None
    rows: dict[str, list[float]] = {}
    for _ in tqdm(range(rounds), desc="bench --jax rounds", unit="round"):
        for n in sizes:
            rows.setdefault(f"numba batched env, N={n}", []).append(4 * n * batched_rate(n, max(3, budget // n), rng))
            for label, devs in devices:
                for dtype in ("float32", "float64"):
                    rows.setdefault(f"JAX {label} {dtype}, N={n}", []).append(
                        4 * n * _jax_engine(n, dtype, devs, budget)
                    )
            if use_vmas:
                rows.setdefault(f"VMAS transport (agent-steps), N={n}", []).append(
                    4 * n * vmas_rate(max(3, budget // n), n)
                )
    med = {k: float(np.median(v)) for k, v in rows.items()}
    ratios = {
        k: v / med[f"numba batched env, N={k.rsplit('N=', 1)[1]}"] for k, v in med.items() if not k.startswith("numba")
    }
    return {"robot_steps_per_s": med, "x_numba": ratios, "rounds": rounds, "numba_threads": numba.get_num_threads(),
            "jax": jax.__version__, "devices": [str(d) for _, ds in devices for d in ds], "scan_steps": JAX_SCAN,
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "function_rates": function_rates()}  # fmt: skip
