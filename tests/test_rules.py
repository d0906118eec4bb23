"""Each controller rule has one home, and the home agrees with an independent statement of the rule.

A rule written twice drifts, and the records depend on every copy's last bit. So each rule is checked
against a closed form written here, and every module that uses it must import the home's object, not
define its own (:func:`test_a_rule_is_defined_only_in_its_home`, which reads the modules' syntax trees).
"""

from __future__ import annotations

import ast
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents import (
    adaptive,
    classical_loop,
    control,
    gainset,
    guard,
    learned,
    loop,
    reference,
    residual,
    schedule,
    space,
    tuned,
)
from agents.control import arm_input_term
from agents.observer import DEFAULT_KAPPA, continuous_matrices
from baselines.protocol import episodes, rollout, scoring
from envs.robosync import portable

ROOT = Path(__file__).resolve().parents[1]
HOMES = {
    "KAPPA_ROOT": "agents/gainset.py",
    "GAIN_KEYS": "agents/gainset.py",
    "check_gain_set": "agents/gainset.py",
    "gains_from_params": "agents/gainset.py",
    "params_from_gains": "agents/gainset.py",
    "gains_version": "agents/gainset.py",
    "set_version": "agents/gainset.py",
    "read_set": "agents/gainset.py",
    "EXCESS": "agents/guard.py",
    "RISE": "agents/guard.py",
    "S_MIN": "agents/guard.py",
    "guard_scale": "agents/guard.py",
    "feedback_torques": "agents/guard.py",
    "arm_input_term": "agents/control.py",
    "chain_input_term": "agents/control.py",
    "coupled_reference": "agents/control.py",
    "slot_heard": "agents/control.py",
    "controller_step": "agents/control.py",
    "check_model_width": "agents/actor.py",
    "model_torques": "agents/classical_loop.py",
    "SETTLE": "baselines/protocol/episodes.py",
    "DIVERGED_COST": "baselines/protocol/episodes.py",
    "elementwise": "envs/robosync/portable.py",
    "json_digest": "envs/robosync/portable.py",
}
"""rule name -> the one module that defines it"""
PENDING: set = set()
"""second copies whose owners replace them by an import in the same change: delete an entry once it is gone"""


def _defined_names(path: Path) -> set[str]:
    """The names a module defines at its top level (assignments, functions, classes), not those it imports."""
    names = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name):
                    names.add(n.id)
    return names


def test_a_rule_is_defined_only_in_its_home():
    files = sorted(p for pkg in ("agents", "envs", "baselines") for p in (ROOT / pkg).rglob("*.py"))
    copies = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        for name in _defined_names(path) & set(HOMES):
            if rel != HOMES[name] and (rel, name) not in PENDING:
                copies.append(f"{rel} defines {name} (its home is {HOMES[name]}: import it from there)")
    assert not copies, "\n".join(copies)


def test_the_users_hold_the_homes_objects():
    assert space.KAPPA_ROOT is gainset.KAPPA_ROOT
    assert tuned.check_gain_set is gainset.check_gain_set
    assert tuned.read_set is gainset.read_set and tuned.set_version is gainset.set_version
    assert adaptive.guard_scale is space.guard_scale is guard.guard_scale
    assert adaptive.feedback_torques is space.feedback_torques is guard.feedback_torques
    assert adaptive.EXCESS is guard.EXCESS and adaptive.RISE is guard.RISE and adaptive.S_MIN is guard.S_MIN
    assert adaptive.exp is space.exp is portable.exp and space.log is portable.log
    assert scoring.elementwise is portable.elementwise
    assert learned.check_model_width is residual.check_model_width
    assert reference.controller_step is loop.controller_step and loop.arm_input_term is arm_input_term
    assert guard.slot_heard is schedule.slot_heard is classical_loop.slot_heard is control.slot_heard


# --- the torque-limit guard ------------------------------------------------------------------------
def _largest_scale(A: float, B: float, C: float) -> float:
    """The largest s in [0, 1] with s^2 A + s B <= C, by bisection (A, B, C >= 0): the rule, stated apart."""
    if A + B <= C:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid * mid * A + mid * B <= C else (lo, mid)
    return lo


def test_the_guard_scale_is_the_largest_that_keeps_the_torque_within_the_limit():
    rng = np.random.default_rng(0)
    N, l, n = 6, 5, 3
    A = rng.uniform(0, 400, (N, l, n)) * (rng.uniform(size=(N, l, n)) > 0.2)
    B = rng.uniform(0, 300, (N, l, n)) * (rng.uniform(size=(N, l, n)) > 0.2)
    limit = 5.0
    s = guard.guard_scale(A, B, limit, np.full((N, l), np.inf))
    C = guard.EXCESS * limit
    want = np.array([[max(guard.S_MIN, min(_largest_scale(a, b, C) for a, b in zip(A[e, i], B[e, i])))
                      for i in range(l)] for e in range(N)])  # fmt: skip
    np.testing.assert_allclose(s, want, rtol=1e-12, atol=1e-14)
    previous = np.full((N, l), 0.1)
    np.testing.assert_array_equal(guard.guard_scale(A, B, limit, previous), np.minimum(s, previous * guard.RISE))


# --- the gain-set parameters -----------------------------------------------------------------------
def test_the_parameters_round_trip_and_place_the_papers_poles():
    rng = np.random.default_rng(1)
    for p, w, z, K in zip(*(rng.uniform(lo, hi, 50) for lo, hi in ((100, 5000), (3, 120), (0.3, 4), (0.005, 2)))):
        g = gainset.gains_from_params(p, w, z, K)
        assert gainset.check_gain_set(g) == g
        np.testing.assert_allclose(gainset.params_from_gains(g), [p, w, z, K], rtol=1e-14)
        A, _ = continuous_matrices(g["L"], g["kappa"])  # the observer's error poles: all at -p
        np.testing.assert_allclose(np.poly(A), np.poly([-p, -p, -p]), rtol=1e-9)
        roots = np.sort_complex(np.roots([1.0, *g["rho"]]))  # eq. (15): -z w +- w sqrt(z^2 - 1)
        d = w * np.sqrt(complex(z * z - 1))
        np.testing.assert_allclose(roots, np.sort_complex([-z * w - d, -z * w + d]), rtol=1e-8, atol=1e-9)
    assert tuple(gainset.kappa_of()) == DEFAULT_KAPPA == tuple(np.poly([-20.0] * 3)[1:])


def test_the_tuner_space_maps_its_actions_by_the_gain_set_rule():
    base = gainset.gains_from_params(700.0, 22.0, 0.8, 0.4)
    sp = space.TunerSpace.from_gains(base)
    np.testing.assert_allclose(sp.gains(np.zeros(4)), [base["L"], *base["rho"], base["K_scale"]], rtol=1e-14)
    np.testing.assert_array_equal(sp.action(base), np.zeros(4))
    actions = np.random.default_rng(4).uniform(-1, 1, (20, 4))
    p, w, z, K = sp.params(actions).T
    g = sp.gains(actions)
    np.testing.assert_array_equal(g[:, 1:3], np.stack(gainset.rho_of(w, z), axis=-1))
    np.testing.assert_array_equal(g[:, 3], K)
    L_exact = p / gainset.KAPPA_ROOT  # L on its grid: within half a step of the grid (a factor e^(1/128))
    assert np.all(np.abs(np.log(g[:, 0] / L_exact)) <= 0.5 / space.L_GRID + 1e-12)


def test_the_versions_are_digests_of_the_checked_values():
    g = tuned.read_gains(tuned.SUITE_GAINS)
    own = hashlib.sha256(json.dumps(g, sort_keys=True).encode()).hexdigest()
    assert gainset.gains_version(g) == gainset.set_version(gainset.FIXED_GAINS, g) == own
    assert gainset.set_version(gainset.GUARDED, g) == hashlib.sha256(f"guarded:{own}".encode()).hexdigest()
    assert tuned.make.version() == gainset.set_version(*gainset.read_set(tuned.SUITE_GAINS))


# --- portable arithmetic ---------------------------------------------------------------------------
@pytest.mark.parametrize("f, ref", [(portable.exp, math.exp), (portable.log, math.log), (portable.log10, math.log10)])
def test_portable_functions_are_libms_bit_for_bit(f, ref):
    x = np.random.default_rng(2).uniform(1e-6, 30.0, (7, 3))
    got = f(x)
    assert got.shape == x.shape and got.dtype == np.float64
    assert [v.hex() for v in got.ravel().tolist()] == [ref(v).hex() for v in x.ravel().tolist()]


# --- the observer's input term ---------------------------------------------------------------------
def test_the_arm_input_term_is_the_inverse_mass_matrix_times_the_applied_torque():
    rng = np.random.default_rng(3)
    for _ in range(20):
        m11, m22 = rng.uniform(1, 3, 2)
        m12 = rng.uniform(-0.9, 0.9) * math.sqrt(m11 * m22)
        tau, limit = rng.uniform(-8, 8, 2), 5.0
        for on in (True, False):
            u = np.empty(2)
            arm_input_term(tau, on, limit, m11, m12, m22, u)
            applied = np.clip(tau, -limit, limit) if on else np.zeros(2)
            np.testing.assert_allclose(u, np.linalg.solve([[m11, m12], [m12, m22]], applied), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("arm", ["paper", "chain3"])
def test_the_model_torque_inverts_the_plant_s_forward_dynamics(arm):
    """``agents.classical``'s model torque (one home: ``classical_loop.model_torques``, which the compiled PD and
    oracle run) is the torque under which the plant's own forward dynamics give the acceleration ``v``: the
    plant's acceleration under random torques, fed back as ``v``, returns those torques."""
    from agents.classical import chain_model_torque, model_torque
    from envs.robosync import chain, dynamics
    from envs.robosync.arms import kernel_tables
    from envs.robosync.scenario import Scenario

    rng = np.random.default_rng(5)
    nominal = Scenario.preset("nominal3" if arm == "chain3" else "nominal").nominal
    table, is_chain = kernel_tables([nominal] * 4)
    nj = nominal.n_links
    q, dq, u = rng.uniform(-2, 2, (4, nj)), rng.uniform(-3, 3, (4, nj)), rng.uniform(-20, 20, (4, nj))
    if is_chain:
        got = chain_model_torque(q, dq, chain.acceleration(q, dq, u, table), table)
    else:
        P = table.T
        a1, a2 = dynamics.acceleration(q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], u[:, 0], u[:, 1], P)
        got = model_torque(q, dq, np.stack([a1, a2], -1), P)
    np.testing.assert_allclose(got, u, rtol=1e-9, atol=1e-9)


# --- the metric window and the cost of failure -----------------------------------------------------
def test_the_window_and_the_failure_cost_have_one_value_each():
    assert episodes.SETTLE == 1.0 and episodes.DIVERGED_COST == 1.0
    assert episodes.failed_metrics()["J"] == episodes.DIVERGED_COST


# --- the batched-policy interface ------------------------------------------------------------------
def test_the_rollout_asks_the_batched_form_for_its_run_path():
    tree = ast.parse(Path(rollout.__file__).read_text(encoding="utf-8"))
    checks = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "isinstance"]
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not checks and "agents.reference" not in imported and "agents.adaptive" not in imported
    assert callable(reference.ControllerBank.run_batched) and callable(adaptive.Scheduler.run_batched)
    assert callable(classical_loop.BatchedClassical.run_batched)


# --- the import graph ------------------------------------------------------------------------------
def _imports(path: Path, modules) -> set[str]:
    """The project modules (of ``modules``) a module imports, at its top or inside functions. ``from P import m``
    of a submodule ``P.m`` imports ``P.m`` (and ``P`` only if it also takes a name that is no submodule)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            subs = {f"{node.module}.{a.name}" for a in node.names} & set(modules)
            out |= subs | ({node.module} if len(subs) < len(node.names) else set())
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


PACKAGES = ("envs", "agents", "baselines")


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_the_packages_import_without_cycles():
    paths = _modules()
    names = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p for p in paths}
    graph = {m: {n for n in _imports(p, names) if n in names and n != m} for m, p in names.items()}
    done, path = set(), []

    def visit(m):
        if m in path:
            raise AssertionError("import cycle: " + " -> ".join(path[path.index(m) :] + [m]))
        if m not in done:
            path.append(m)
            for n in sorted(graph[m]):
                visit(n)
            path.pop()
            done.add(m)

    for m in sorted(graph):
        visit(m)


MAX_MODULE_LINES, MAX_FUNCTION_LINES = 600, 80


def test_modules_and_functions_stay_short_and_import_other_packages_at_the_top():
    """No module over 600 lines, no function over 80, and no import inside a function from another of the three
    packages (an optional dependency, e.g. JAX, is imported at the top of a module of its own)."""
    long_modules, long_functions, inner = [], [], []
    for path in _modules():
        text, rel = path.read_text(encoding="utf-8"), path.relative_to(ROOT).as_posix()
        if text.count("\n") > MAX_MODULE_LINES:
            long_modules.append(f"{rel} ({text.count(chr(10))} lines)")
        for fn in ast.walk(ast.parse(text)):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if fn.end_lineno - fn.lineno + 1 > MAX_FUNCTION_LINES:
                long_functions.append(f"{rel}:{fn.lineno} {fn.name} ({fn.end_lineno - fn.lineno + 1} lines)")
            for node in ast.walk(fn):
                module = node.module if isinstance(node, ast.ImportFrom) else None
                names = [module] if module else [a.name for a in node.names] if isinstance(node, ast.Import) else []
                inner += [f"{rel}:{node.lineno} {fn.name} imports {m}" for m in names
                          if m and m.split(".")[0] in PACKAGES and m.split(".")[0] != path.relative_to(ROOT).parts[0]]  # fmt: skip
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"
    assert not inner, f"imports inside functions across packages: {inner}"
