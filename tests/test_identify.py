"""Sim-to-real: the plant against a real arm's records, the logs ``robosync identify`` reads, the fit, and
an identified arm as a scenario's robots.

The records are a slice of RealAIGym's open double pendulum (``tests/data/realaigym``, BSD 3-Clause),
the owners' identified parameters in ``envs.robosync.hardware``. The owners' model is written again
below from its equations (joint-axis inertias, one rotor inertia with ``+gr^2 Ir`` on both diagonals,
``+Ir`` on M11 and ``-gr Ir`` on M12, friction ``b dq + cf arctan(100 dq)``) in NumPy, batched over
the prediction windows: an implementation independent of the plant's kernel.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from baselines.identify import predict
from baselines.identify.armfile import load_arm, save_arm
from baselines.identify.fit import FitOptions, fit
from baselines.identify.logs import Log, from_columns, load_log, load_runs, save_log
from envs.robosync import hardware
from envs.robosync.dynamics import ArmParams, LumpedArm
from envs.robosync.scenario import Scenario

ROOT = pathlib.Path(__file__).resolve().parents[1]
SLICE = ROOT / "tests" / "data" / "realaigym" / "sysid_slice.npz"


@functools.cache
def records() -> dict[str, Log]:
    """The committed runs by name (``design_A.0_00`` ...), as logs (measured torques as ``u``)."""
    return load_runs(SLICE)


def owners_params(run: str) -> dict:
    return hardware.OWNERS["realaigym_A0" if run.startswith("design_A.0") else "realaigym_C0"]


def owners_acceleration(x, u, p):
    """The owners' model (module docstring): ``ddq`` for states ``x`` (4, W) and torques ``u`` (2, W)."""
    (m1, m2), (l1, _), (r1, r2), (J1, J2) = p["m"], p["l"], p["r"], p["I"]
    Ir, gr, g, b, cf = p["Ir"], p["gr"], p["g"], p["b"], p["cf"]
    q1, q2, v1, v2 = x
    c, s, h = np.cos(q2), np.sin(q2), m2 * l1 * r2
    m11 = J1 + J2 + m2 * l1**2 + 2 * h * c + gr**2 * Ir + Ir
    m12 = J2 + h * c - gr * Ir
    m22 = J2 + gr**2 * Ir
    n1 = -h * s * (2 * v1 * v2 + v2**2) + g * ((m1 * r1 + m2 * l1) * np.sin(q1) + m2 * r2 * np.sin(q1 + q2))
    n2 = h * s * v1**2 + g * m2 * r2 * np.sin(q1 + q2)
    f1 = u[0] - n1 - b[0] * v1 - cf[0] * np.arctan(100 * v1)
    f2 = u[1] - n2 - b[1] * v2 - cf[1] * np.arctan(100 * v2)
    det = m11 * m22 - m12 * m12
    return np.array([(m22 * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det])


def owners_predictor(p):
    """``predict`` of ``rms_by_horizon`` for the owners' model: classic RK4, ``N_SUB`` steps per sample."""

    def rollouts(log, starts, steps):
        x = np.stack([log.q[starts, 0], log.q[starts, 1], log.dq[starts, 0], log.dq[starts, 1]])
        out = [x[:2].T.copy()]
        deriv = lambda x, u: np.concatenate([x[2:], owners_acceleration(x, u, p)])  # noqa: E731
        for k in range(steps):
            j = starts + k
            h, u = (log.t[j + 1] - log.t[j]) / predict.N_SUB, log.u[j].T
            for _ in range(predict.N_SUB):
                k1 = deriv(x, u)
                k2 = deriv(x + 0.5 * h * k1, u)
                k3 = deriv(x + 0.5 * h * k2, u)
                k4 = deriv(x + h * k3, u)
                x = x + h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
            out.append(x[:2].T.copy())
        return np.stack(out, axis=1)

    return rollouts


# --- the hardware figure --------------------------------------------------------------------------


@pytest.mark.parametrize("run", sorted(records()))
def test_plant_predicts_the_real_arm_as_well_as_its_owners_model(run):
    """From the measured state every 0.1 s, open loop under the measured torques: robosync's plant with the
    owners' parameters (rotors included, tanh for their arctan) within 1.05x of the owners' model's RMS
    position error at 50, 100 and 200 ms on every committed run; without the rotors it is worse than that."""
    log, p = records()[run], owners_params(run)
    owners = predict.rms_by_horizon([log], owners_predictor(p))
    plant = predict.rms_by_horizon([log], predict.model_predictor(hardware.from_owners(p).row()))
    no_rotor = predict.rms_by_horizon([log], predict.model_predictor(hardware.from_owners(p, rotor=False).row()))
    still = predict.rms_by_horizon([log], predict.constant_velocity)
    assert np.all(plant <= 1.05 * owners), (plant, owners)
    assert no_rotor[-1] > 1.1 * owners[-1], (no_rotor, owners)
    assert np.all(plant < still)


def test_windows_start_every_tenth_of_a_second_and_reach_each_horizon():
    log = records()["design_A.0_00"]
    starts, offsets = predict.windows(log, predict.HORIZONS, 0.1)
    np.testing.assert_allclose(np.diff(log.t[starts]), 0.1, atol=0.006)
    reached = log.t[starts[:, None] + offsets] - log.t[starts][:, None]
    np.testing.assert_allclose(reached, np.broadcast_to(predict.HORIZONS, reached.shape), atol=0.003)


# --- logs -----------------------------------------------------------------------------------------


def test_logs_round_trip_through_csv_and_npz_and_differentiate_missing_velocities(tmp_path):
    log = records()["design_C.0_03"].between(0.0, 1.0)
    save_log(log, tmp_path / "run.csv")
    back = load_log(tmp_path / "run.csv")
    np.testing.assert_allclose(back.q, log.q, rtol=1e-8, atol=1e-12)
    np.savez(tmp_path / "run.npz", t=log.t, q1=log.q[:, 0], q2=log.q[:, 1], u1=log.u[:, 0], u2=log.u[:, 1])
    no_velocity = load_log(tmp_path / "run.npz")
    np.testing.assert_allclose(no_velocity.dq, np.gradient(log.q, log.t, axis=0))
    with pytest.raises(ValueError, match="has no column 'u2'"):
        from_columns({"t": log.t, "q1": log.q[:, 0], "q2": log.q[:, 1], "u1": log.u[:, 0]}, "bad")
    with pytest.raises(ValueError, match="times must increase"):
        Log(log.t[::-1].copy(), log.q, log.dq, log.u)


# --- identify --------------------------------------------------------------------------------------


def test_arm_files_round_trip_and_become_a_scenarios_robots(tmp_path):
    from baselines.protocol.episodes import evaluate_episode

    arm = hardware.preset("realaigym_C0")
    save_arm(arm, tmp_path / "arm.json", report={"note": "kept"})
    assert load_arm(tmp_path / "arm.json") == arm
    assert json.loads((tmp_path / "arm.json").read_text())["report"] == {"note": "kept"}
    arms = {"mass": ArmParams(), "lumped": LumpedArm.from_arm(ArmParams())}
    runs = {kind: evaluate_episode("reference", dataclasses.replace(Scenario.preset("nominal"), robots=(arm,) * 4,
                                                                      nominal=arm, name=kind), 0, duration=2.0)
            for kind, arm in arms.items()}  # fmt: skip
    assert runs["lumped"]["error"] is None
    assert runs["lumped"]["J"] == pytest.approx(runs["mass"]["J"], rel=1e-9)  # the same row, the same episode


@pytest.mark.slow
def test_identify_fits_real_runs_and_predicts_held_out_runs_as_well_as_the_owners_parameters(tmp_path):
    """``robosync identify`` on two runs of design A.0, scored on a third: at least as good as the owners'
    published parameters at every horizon; the parameter file it writes is a scenario's robots."""
    runs = records()
    for name in ("design_A.0_00", "design_A.0_03", "design_A.0_11"):
        save_log(runs[name], tmp_path / f"{name}.csv")
    out = tmp_path / "arm.json"
    cmd = [sys.executable, "-m", "baselines.cli", "identify", str(tmp_path / "design_A.0_00.csv"),
           str(tmp_path / "design_A.0_03.csv"), "--holdout", str(tmp_path / "design_A.0_11.csv"),
           "--compare", "realaigym_A0", "--out", str(out), "--plot", str(tmp_path / "fit.png")]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    rms = json.loads(out.read_text())["report"]["rms_rad"]
    identified, owners = np.array(rms["identified"]), np.array(rms["compare: realaigym_A0"])
    assert np.all(identified <= owners), (identified, owners)
    assert np.all(identified < np.array(rms["constant velocity"]))
    assert (tmp_path / "fit.png").stat().st_size > 0
    # ... and the file is a scenario's robots, scored like any
    from baselines.protocol.episodes import evaluate_episode

    arm = load_arm(out)
    sc = dataclasses.replace(Scenario.preset("nominal"), robots=(arm,) * 4, nominal=arm, name="identified")
    record = evaluate_episode("reference", sc, 0, duration=2.0)
    assert record["error"] is None and np.isfinite(record["J"])


def test_fit_recovers_a_known_arm_from_its_own_simulated_log():
    """Logs simulated by the plant itself (the testbed's torques, design C.0's parameters): the fit's
    open-loop error is far below the start's, and its constants are close to the truth."""
    truth = hardware.preset("realaigym_C0")
    options = FitOptions(sharpness=truth.w1[0], max_nfev=30)
    logs = []
    for name in ("design_C.0_00", "design_C.0_03"):
        real = records()[name].between(0.0, 2.0)
        x = np.array([*real.q[0], *real.dq[0]])
        q = [x[:2].copy()]
        for j in range(len(real.t) - 1):
            predict.rk4_robot(x, real.u[j, 0], real.u[j, 1], truth.row(), (real.t[j + 1] - real.t[j]) / 2, 2)
            q.append(x[:2].copy())
        logs.append(from_columns({"t": real.t, "q1": np.array(q)[:, 0], "q2": np.array(q)[:, 1],
                                  "u1": real.u[:, 0], "u2": real.u[:, 1]}, name))  # fmt: skip
    result = fit(logs, options)
    assert result.rms < 0.1 * result.start_rms
    for f in ("a1", "a2", "a3", "b1", "b2"):
        assert getattr(result.arm, f) == pytest.approx(getattr(truth, f), rel=0.1), f
