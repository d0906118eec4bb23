"""The JAX engine against the numba world: the plant on every suite-v1 scenario (float64 to 1e-9 rad,
float32 to 1e-4 rad after 1 s under the same actions), the reference controller's closed loop (J to
1e-6 relative), the functional API's contracts, the Gymnasium adapter and the PPO example. Skipped
without JAX (the core install)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import envs  # noqa: E402, F401 - registers the envs
from agents.observer import continuous_matrices, hold_discretize  # noqa: E402, F401
from agents.reference import ReferenceController  # noqa: E402
from baselines.protocol.episodes import SEED_SETS, check_scenario, episode_metrics, run_policy  # noqa: E402
from baselines.protocol.policies import load_policy  # noqa: E402
from baselines.protocol.rollout import Rollout  # noqa: E402
from envs.robosync.jax import fastmath, plant  # noqa: E402
from envs.robosync.jax import reference as jr  # noqa: E402
from envs.robosync.jax import world as jw  # noqa: E402
from envs.robosync.suites import SUITES  # noqa: E402
from envs.robosync.world import World  # noqa: E402

V1 = SUITES["v1"].names
SEEDS = SEED_SETS["test"][:2]
ROOT = Path(__file__).resolve().parents[1]


def _cut(name: str, duration: float = 1.0):
    """The suite's scenario cut to ``duration`` (a later ``t_on`` moved to half of it: ``paper``)."""
    t_on = SUITES["v1"].scenario(name).t_on
    return SUITES["v1"].scenario(name, duration=duration, t_on=t_on if t_on < duration else duration / 2)


def _numba_and_jax(name: str, dtype: str, seeds=SEEDS, duration: float = 1.0):
    """:func:`_cut`'s scenario, a numba world of ``seeds`` and the JAX states of the same episodes."""
    sc = _cut(name, duration)
    world = World(sc, len(seeds))
    for e, s in enumerate(seeds):
        world.reset_env(e, np.random.default_rng(s))
    with jax.enable_x64(dtype == "float64"):
        states = jw.states_from_seeds(jw.make_params(sc, dtype), seeds)
    return sc, world, states


def _drive(states, actions):
    """The true q of every step (T, N, l, n) under ``actions`` (T, N, l, n), in one scan."""

    def body(s, a):
        s, _, _, _ = jax.vmap(jw.step)(s, a)
        return s, s.q

    final, qs = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(states, actions)
    return final, np.asarray(qs)


def _plant_gap(name: str, dtype: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Largest |q_jax - q_numba| over the first second of ``name`` under one random torque sequence (the
    same for both), and both engines' diverged flags."""
    sc, world, states = _numba_and_jax(name, dtype)
    rng = np.random.default_rng(7)
    lim = min(sc.torque_limit, 5.0)
    actions = rng.uniform(-lim, lim, (sc.n_steps, len(SEEDS), sc.n_robots, sc.n_joints))
    with jax.enable_x64(dtype == "float64"):
        final, qs = _drive(states, jnp.asarray(actions, states.q.dtype))
    gap = 0.0
    for k in range(sc.n_steps):
        world.step(actions[k])
        gap = max(gap, float(np.abs(world.x[..., : sc.n_joints] - qs[k]).max()))
    return gap, world.diverged.copy(), np.asarray(final.diverged)


@pytest.mark.slow
@pytest.mark.parametrize(("precision", "tolerance"), [("float64", 1e-9), ("float32", 1e-4)])
@pytest.mark.parametrize("name", V1)
def test_the_plant_equals_the_numba_world_within_its_precision_s_tolerance(name, precision, tolerance):
    """After 1 s of the same torques: within 1e-9 rad in float64, 1e-4 rad in float32, and the same
    divergence flags (none diverges where numba's does not)."""
    gap, numba_diverged, jax_diverged = _plant_gap(name, precision)
    print(f"{name} {precision} plant gap {gap:.2e} rad")
    assert gap < tolerance, f"{name}: {gap:.2e} rad"
    assert (numba_diverged == jax_diverged).all()


def _jax_records(name: str, dtype: str, seeds, shift: float = 0.0) -> list[dict]:
    """The leaderboard's metrics (``episode_metrics``) of the JAX closed loop of the reference controller
    (``shift``: added to every true initial joint position, after the first measurement)."""
    sc = check_scenario(name, {}, SUITES["v1"])
    with jax.enable_x64(dtype == "float64"):
        states = jw.states_from_seeds(jw.make_params(sc, dtype), seeds)
        states = dataclasses.replace(states, q=states.q + shift)
        final, _, rec = jr.closed_loop(states, jr.controller_params(ReferenceController(sc), sc), sc.n_steps)
        rec = jax.tree.map(lambda a: np.asarray(a, np.float64) if a.dtype != bool else np.asarray(a), rec)
        steps, diverged = np.asarray(final.step), np.asarray(final.diverged)
    out = []
    for e in range(len(seeds)):
        k = int(steps[e])
        r = Rollout(np.arange(1, k + 1) * sc.control_dt, rec.q[:k, e], rec.y_d[:k, e], rec.applied[:k, e],
                    np.zeros_like(rec.q[:k, e]), rec.saturated[:k, e], bool(diverged[e]), sc.t_on, sc.duration,
                    sc.coupling_array)  # fmt: skip
        out.append(episode_metrics(r))
    return out


CLOSED_LOOP = ("saturated", "nominal3", "delayed")
"""the closed-loop check's scenarios (whole episodes: minutes each on 2 cores): the torque limit binding,
3-link arms, noise + encoder + delay; every suite-v1 scenario was measured once (``docs/jax.md``)"""


@pytest.mark.slow
@pytest.mark.parametrize("name", CLOSED_LOOP)
def test_closed_loop_reference_J_equals_the_leaderboards(name):
    """float64: J within 1e-6 relative of the numba loop's (``run_policy``, the leaderboard's path)."""
    sc = check_scenario(name, {}, SUITES["v1"])
    numba = run_policy("reference", load_policy("reference"), name, sc, SEEDS, {})
    for want, got in zip(numba, _jax_records(name, "float64", SEEDS)):
        print(f"{name} float64 seed {want['seed']} J {got['J']:.12g} numba {want['J']:.12g}")
        assert not got["diverged"] and abs(got["J"] - want["J"]) <= 1e-6 * want["J"], (name, got["J"], want["J"])


DELAYED_FLOAT32 = (
    "delayed seed 1001's J is not determined to 5 % at float32's precision: in float64, moving every "
    "initial joint position by 1e-7 rad (about a float32 ulp at 1 rad) moves it by +33 % "
    "(test_delayed_seed_1001s_J_moves_with_a_1e_7_rad_shift); float32's J passes or not by its rounding"
)


@pytest.mark.slow
@pytest.mark.parametrize("name", [*CLOSED_LOOP[:2], pytest.param("delayed", marks=pytest.mark.xfail(
    strict=False, reason=DELAYED_FLOAT32))])  # fmt: skip
def test_float32_closed_loop_does_not_diverge_and_keeps_J(name):
    """float32: no diverged episode, J within 5 % of the numba loop's."""
    sc = check_scenario(name, {}, SUITES["v1"])
    numba = run_policy("reference", load_policy("reference"), name, sc, SEEDS, {})
    for want, got in zip(numba, _jax_records(name, "float32", SEEDS)):
        assert not got["diverged"] and abs(got["J"] - want["J"]) <= 5e-2 * want["J"], (name, got["J"], want["J"])


@pytest.mark.slow
def test_delayed_seed_1001s_J_moves_with_a_1e_7_rad_shift():
    """Why the float32 J on ``delayed`` is an expected failure: in float64, every true initial joint position
    moved by 1e-7 rad moves seed 1001's J by more than 10 % (measured: +33 %; -1e-7 rad: +8 %; 1e-8 rad:
    nothing) and seed 1000's by less than 1 % (0.06 %)."""
    base, shifted = (_jax_records("delayed", "float64", SEEDS, shift) for shift in (0.0, 1e-7))
    moved = [abs(b["J"] - s["J"]) / b["J"] for b, s in zip(base, shifted)]
    assert moved[0] < 1e-2 and moved[1] > 0.1, moved


# --- a GPU: the same programs on it and on the CPU --------------------------------------------------
def _gpu():
    """JAX's first GPU, or None (the CPU build: these tests skip)."""
    try:
        return jax.devices("gpu")[0]
    except RuntimeError:
        return None


OTHER = _gpu()
"""the device set against the CPU: a GPU where JAX sees one (the CPU's JAX is set against the numba world above,
so a GPU within the same tolerance of the CPU's JAX is within twice it of the numba world)"""
needs_gpu = pytest.mark.skipif(OTHER is None, reason="JAX sees no GPU (docs/jax.md: JAX's CUDA build)")


def _on_both(f, *args):
    """``f(*args)`` with ``args`` committed to the CPU and to :data:`OTHER`: both results as NumPy pytrees (random
    keys left as they are)."""
    host = lambda a: a if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key) else np.asarray(a)  # noqa: E731
    run = lambda device: jax.tree.map(host, f(*jax.device_put(args, device)))  # noqa: E731
    return run(jax.devices("cpu")[0]), run(OTHER)


@needs_gpu
@pytest.mark.parametrize(("precision", "tolerance"), [("float64", 1e-9), ("float32", 1e-4)])
@pytest.mark.parametrize("name", V1)
def test_on_a_gpu_the_plant_equals_the_cpus_within_its_precisions_tolerance(name, precision, tolerance):
    """After 1 s of the same torques (8 envs, JAX's own draws): the GPU's q within 1e-9 rad of the CPU's in
    float64, 1e-4 rad in float32, and the same divergence flags."""
    sc = _cut(name)
    with jax.enable_x64(precision == "float64"):
        params = jw.make_params(sc, precision)
        states = jw.reset_batch(jax.random.split(jax.random.key(5), 8), params)
        lim = min(sc.torque_limit, 5.0)
        actions = jax.random.uniform(jax.random.key(6), (sc.n_steps, *states.q.shape), states.q.dtype, -lim, lim)
        (cpu_final, cpu_q), (gpu_final, gpu_q) = _on_both(_drive, states, actions)
    gap = float(np.abs(gpu_q - cpu_q).max())
    print(f"{name} {precision} GPU-CPU plant gap {gap:.2e} rad")
    assert gap < tolerance, f"{name}: {gap:.2e} rad"
    np.testing.assert_array_equal(gpu_final.diverged, cpu_final.diverged)


@needs_gpu
@pytest.mark.parametrize("name", CLOSED_LOOP[:2])
def test_on_a_gpu_the_closed_loop_reference_J_equals_the_cpus(name):
    """float64, whole episodes of two envs (JAX's own draws): each env's return within 1e-6 relative of the CPU's
    JAX, and no divergence."""
    sc = check_scenario(name, {}, SUITES["v1"])
    with jax.enable_x64(True):
        states = jw.reset_batch(jax.random.split(jax.random.key(8), 2), jw.make_params(sc, "float64"))
        cp = jr.controller_params(ReferenceController(sc), sc)
        loop = lambda s: jr.closed_loop(s, cp, sc.n_steps, record=False)  # noqa: E731
        (cpu_final, cpu_rewards, _), (gpu_final, gpu_rewards, _) = _on_both(loop, states)
    print(f"{name} return CPU {cpu_rewards.sum(0)} GPU {gpu_rewards.sum(0)}")
    assert not cpu_final.diverged.any() and not gpu_final.diverged.any()
    np.testing.assert_allclose(gpu_rewards.sum(0), cpu_rewards.sum(0), rtol=1e-6)


# --- the functional API ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def params():
    return jw.make_params("disturbance", "float32", duration=0.05)


def test_reset_and_step_are_pure_and_batch_with_vmap(params):
    keys = jax.random.split(jax.random.key(3), 4)
    a, b = jw.reset_batch(keys, params), jw.reset_batch(keys, params)
    assert jax.tree.all(jax.tree.map(lambda x, y: bool((x == y).all()), a, b))
    one = jw.reset(keys[1], params)
    np.testing.assert_array_equal(np.asarray(one.q), np.asarray(a.q[1]))
    actions = jnp.ones((4, params.n_robots, params.n_joints), jnp.float32)
    s, obs, reward, done = jw.step_batch(a, actions)
    assert obs.shape == (4, params.obs_size) and obs.dtype == jnp.float32
    assert reward.shape == done.shape == (4,) and not bool(done.any())
    s1, obs1, reward1, _ = jax.jit(jw.step)(one, actions[0])
    np.testing.assert_allclose(np.asarray(obs1), np.asarray(obs[1]), rtol=1e-6, atol=1e-6)


def test_the_plants_batched_loop_equals_one_envs_bit_for_bit_and_differentiates():
    """``plant.advance`` under ``jax.vmap`` (its own batching: one flat axis of envs x robots), nested, and with
    an unbatched argument: every env's numbers are the unbatched call's, bit for bit; ``jax.grad`` and
    ``jax.jvp`` go through it (float64: the gradient against a central difference)."""
    with jax.enable_x64(True):
        p = jw.make_params("nominal3", "float64", duration=0.05)
        sc = p.scenario
        s = jw.reset_batch(jax.random.split(jax.random.key(5), 6), p)
        u = jax.random.uniform(jax.random.key(6), s.q.shape, jnp.float64, -5.0, 5.0)
        links = s.episode.links[:, 0] * (1.0 + 0.05 * jnp.arange(6))[:, None, None, None]  # each env its own arms
        f = jax.jit(lambda q, dq, u, P: plant.advance(q, dq, u, P, sc.physics_dt, sc.substeps))
        q, dq = jax.vmap(f)(s.q, s.dq, u, links)
        for i in range(6):
            qi, dqi = f(s.q[i], s.dq[i], u[i], links[i])
            np.testing.assert_array_equal(np.asarray(qi), np.asarray(q[i]))
            np.testing.assert_array_equal(np.asarray(dqi), np.asarray(dq[i]))
        pair = lambda a: a.reshape(2, 3, *a.shape[1:])  # noqa: E731
        nested, _ = jax.vmap(jax.vmap(f))(pair(s.q), pair(s.dq), pair(u), pair(links))
        np.testing.assert_array_equal(np.asarray(nested).reshape(q.shape), np.asarray(q))
        shared, _ = jax.vmap(f, in_axes=(0, 0, 0, None))(s.q, s.dq, u, links[1])
        np.testing.assert_array_equal(np.asarray(shared[2]), np.asarray(f(s.q[2], s.dq[2], u[2], links[1])[0]))
        assert not np.array_equal(np.asarray(shared[2]), np.asarray(q[2]))
        loss = lambda u: jnp.sum(jax.vmap(f)(s.q, s.dq, u, links)[1] ** 2)  # noqa: E731
        grad = np.asarray(jax.grad(loss)(u))
        e = np.zeros(u.shape)
        e[2, 1, 0] = 1e-4
        central = (loss(u + e) - loss(u - e)) / 2e-4
        np.testing.assert_allclose(grad[2, 1, 0], float(central), rtol=1e-6)
        _, tangent = jax.jvp(loss, (u,), (jnp.asarray(e / 1e-4),))
        np.testing.assert_allclose(float(tangent), grad[2, 1, 0], rtol=1e-9)


def test_the_plants_flat_loop_pads_power_of_two_batches_and_keeps_each_envs_numbers():
    """``padded_length``: an odd number of cache lines from one cache way up (8192 envs x 4 robots: 32784 float32,
    32776 float64 elements), the length itself below; the padded batch's envs are the unbatched calls' bit for bit."""
    assert plant.padded_length(100, 8) == 100 and plant.padded_length(520, 8) == 520
    assert plant.padded_length(32768, 4) == 32784 and plant.padded_length(32768, 8) == 32776
    assert plant.padded_length(1100, 4) == 1104 and plant.padded_length(1024, 4) == 1040
    with jax.enable_x64(True):
        p = jw.make_params("nominal", "float64", duration=0.05)
        sc = p.scenario
        s = jw.reset_batch(jax.random.split(jax.random.key(7), 128), p)  # 512 robots: padded to 520
        u = jax.random.uniform(jax.random.key(8), s.q.shape, jnp.float64, -5.0, 5.0)
        links = s.episode.links[:, 0] * (1.0 + 0.01 * jnp.arange(128))[:, None, None, None]
        f = jax.jit(lambda q, dq, u, P: plant.advance(q, dq, u, P, sc.physics_dt, sc.substeps))
        q, dq = jax.vmap(f)(s.q, s.dq, u, links)
        for i in (0, 77, 127):
            qi, dqi = f(s.q[i], s.dq[i], u[i], links[i])
            np.testing.assert_array_equal(np.asarray(qi), np.asarray(q[i]))
            np.testing.assert_array_equal(np.asarray(dqi), np.asarray(dq[i]))


def test_the_plants_ldl_solve_solves():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(4, 4))
    M, b = A @ A.T + 4 * np.eye(4), rng.normal(size=4)
    with jax.enable_x64(True):
        x = plant.ldl_solve([[jnp.float64(v) for v in row] for row in M], [jnp.float64(v) for v in b])
    np.testing.assert_allclose(np.array(x, float), np.linalg.solve(M, b), rtol=1e-12)


def test_reset_draws_the_scenarios_distributions(params):
    sc = params.scenario
    s = jw.reset_batch(jax.random.split(jax.random.key(0), 256), params)
    q = np.asarray(s.q)
    assert q.min() >= sc.initial_state.q_low and q.max() <= sc.initial_state.q_high and q.std() > 0.4
    mass = np.asarray(s.episode.links[:, 0, :, 0, 0]) / sc.robots[0].m1  # spread factor of link 1's mass
    assert mass.min() >= sc.spread.mass[0] - 1e-6 and mass.max() <= sc.spread.mass[1] + 1e-6
    pert = s.episode.pert
    assert pert.kind.shape == (256, 6) and set(np.unique(np.asarray(pert.kind))) <= {0, 1, 2}
    assert np.asarray(pert.mask).sum(-1).tolist() == [[1.0] * 6] * 256  # one robot each
    amp = np.abs(np.asarray(pert.amp))
    assert amp.max() <= 10.0 and amp.max() > 9.0


def test_a_finished_episode_stays_as_it_is(params):
    s = jw.reset(jax.random.key(0), params)
    step = jax.jit(jw.step)
    for _ in range(params.scenario.n_steps):
        s, _, _, done = step(s, jnp.zeros((params.n_robots, params.n_joints)))
    assert bool(done) and int(s.step) == params.scenario.n_steps
    after, _, reward, done = step(s, jnp.ones((params.n_robots, params.n_joints)))
    assert bool(done) and float(reward) == 0.0 and int(after.step) == int(s.step)
    np.testing.assert_array_equal(np.asarray(after.q), np.asarray(s.q))


def test_float64_needs_the_64_bit_mode_and_says_how():
    p = jw.make_params("nominal", "float64", duration=0.05)
    with jax.enable_x64(False), pytest.raises(ValueError, match="jax_enable_x64"):
        jw.reset(jax.random.key(0), p)
    with jax.enable_x64(True):
        assert jw.reset(jax.random.key(0), p).q.dtype == jnp.float64
    with pytest.raises(ValueError, match="dtype must be one of"):
        jw.make_params("nominal", "float16")


def test_sensor_delay_repeats_the_first_measurement_then_lags(params):
    p = jw.make_params("delayed", "float32", duration=0.05, sensor_noise=0.0, encoder_resolution=None)
    s = jw.reset(jax.random.key(1), p)
    first = np.asarray(s.measured)
    qs = [np.asarray(s.q)]
    step = jax.jit(jw.step)
    for k in range(4):
        s, _, _, _ = step(s, jnp.full((p.n_robots, p.n_joints), 3.0))
        qs.append(np.asarray(s.q))
        want = first if k + 1 < 2 else qs[k + 1 - 2]
        np.testing.assert_array_equal(np.asarray(s.measured), want)
    assert not np.array_equal(qs[-1], qs[0])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_plants_sine_and_cosine_are_within_2_5_ulp_of_numpys(dtype):
    """``fastmath.sincos`` against NumPy's float64 ``sin``/``cos`` over the whole range its reduction is exact
    in, at random points and at the representable neighbours of multiples of pi/2 (where the result is tiny
    and a poor reduction shows): the largest error in units of the dtype's last place."""
    R = fastmath.EXACT_REDUCTION[dtype]
    rng = np.random.default_rng(0)
    k = np.arange(-int(R / (np.pi / 2)), int(R / (np.pi / 2)) + 1, 1 if dtype == "float32" else 97)
    near = (k * (np.pi / 2)).astype(dtype)
    x = np.concatenate([rng.uniform(-R, R, 400_000), rng.uniform(-4.0, 4.0, 400_000)]).astype(dtype)
    x = np.concatenate([x, near, np.nextafter(near, np.inf).astype(dtype), np.nextafter(near, -np.inf).astype(dtype)])
    with jax.enable_x64(dtype == "float64"):
        got = [np.asarray(a, np.float64) for a in jax.jit(fastmath.sincos)(jnp.asarray(x))]
    for g, want in zip(got, (np.sin(x.astype(np.float64)), np.cos(x.astype(np.float64)))):
        ulp = np.spacing(np.abs(want).astype(dtype)).astype(np.float64)
        err = np.abs(g - want) / ulp
        assert err.max() < 2.5, (dtype, float(err.max()), float(x[err.argmax()]))
    with pytest.raises(ValueError, match="float32 or float64"):
        fastmath.sincos(jnp.arange(3))


def test_the_observer_matrices_are_the_reference_controllers():
    sc = SUITES["v1"].scenario("nominal")
    ctrl = ReferenceController(sc)
    cp = jr.controller_params(ctrl, sc)
    Ad, G0, G1 = hold_discretize(*continuous_matrices(20.0, (60.0, 1200.0, 8000.0)), sc.control_dt)
    np.testing.assert_array_equal(np.array(cp.Ad)[0], ctrl.bank.Ad[0, 0])
    np.testing.assert_allclose(np.array(cp.Ad)[0], Ad, rtol=1e-12)
    with pytest.raises(ValueError, match="plain allocation"):
        jr.controller_params(ReferenceController(sc, allocation="prioritized"), sc)


# --- the Gymnasium adapter ----------------------------------------------------------------------
def test_the_vector_env_steps_resets_and_autoresets_next_step():
    import gymnasium

    envs_ = gymnasium.make_vec("envs:RoboSyncJax-v0", num_envs=3, scenario="nominal", duration=0.003)
    obs, infos = envs_.reset(seed=0)
    again, _ = envs_.reset(seed=0)
    np.testing.assert_array_equal(obs, again)
    assert envs_.observation_space.contains(obs)
    zeros = np.zeros(envs_.action_space.shape, np.float32)
    for k in range(3):
        obs, rewards, terminated, truncated, infos = envs_.step(zeros)
        assert rewards.shape == (3,) and not terminated.any()
        assert truncated.all() == (k == 2)
    obs, rewards, terminated, truncated, infos = envs_.step(zeros)  # NEXT_STEP: the reset step
    assert (rewards == 0).all() and not truncated.any() and np.allclose(infos["t"], 0.0)
    with pytest.raises(ValueError, match="must have shape"):
        envs_.step(np.zeros((3, 7), np.float32))


# --- the benchmark ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_bench_jax_sets_the_engines_side_by_side_at_a_tiny_size():
    from baselines.bench import jax_engine

    res = jax_engine.jax_measure(steps=100, rounds=1, vmas=False, sizes=(64,))
    rates = res["robot_steps_per_s"]
    cases = ["numba batched env, N=64", "JAX CPU, 1 device float32, N=64", "JAX CPU, 1 device float64, N=64"]
    assert set(cases) <= set(rates) and all(rates[c] > 0 for c in cases)
    assert res["x_numba"][cases[1]] == pytest.approx(rates[cases[1]] / rates[cases[0]])
    assert len(res["function_rates"]) == 8 and min(res["function_rates"].values()) > 0
    assert res["errors"] == {}
    with pytest.raises(ValueError, match="JAX platforms must be some of cpu, gpu, got tpu"):
        jax_engine.jax_measure(steps=100, rounds=1, vmas=False, sizes=(64,), platforms=("tpu",))


# --- the PPO example -------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_ppo_example_learns_to_beat_zero_torque():
    """2e6 control steps (about 20 s): the deterministic policy's mean reward per step on 64 fresh episodes is at
    most 0.75 of zero torque's cost (measured at seeds 0, 1, 2: 0.44, 0.52, 0.55 of it; the reference controller
    about 0.33); a ``--repeat`` that does not divide the episode is one line."""
    run = lambda *argv: subprocess.run([sys.executable, str(ROOT / "examples" / "ppo_jax.py"), *argv],  # noqa: E731
                                       capture_output=True, text=True, timeout=600, cwd=ROOT,
                                       env={**_env(), "PYTHONPATH": str(ROOT)})  # fmt: skip
    out = run("--total-timesteps", "2000000", "--eval-envs", "64")
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("update")]
    assert len(lines) >= 10 and all(math.isfinite(float(ln.split("return")[1].split()[0])) for ln in lines)
    score = out.stdout.split("mean reward per step): ")[1]
    learned, zero, reference = (float(part.split()[-1].rstrip(",")) for part in score.split(", "))
    print(f"PPO {learned}, zero torque {zero}, reference {reference}")
    assert zero < reference < 0 and zero * 0.75 < learned < 0, (learned, zero)
    bad = run("--repeat", "7", "--duration", "0.2")
    assert bad.returncode != 0 and "--repeat must divide the episode's 200 control steps, got 7" in bad.stderr
    assert "Traceback" not in bad.stderr


def _env() -> dict:
    import os

    return dict(os.environ)
