"""The episode metrics against hand-computed values, and evaluate_episode's records and errors."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from baselines.cli import main
from baselines.protocol.episodes import DIVERGED_COST, METRICS, SETTLE, episode_metrics, evaluate_episode
from baselines.protocol.policies import BUILTIN, is_privileged, load_policy
from baselines.protocol.rollout import Rollout

SHORT = {"duration": 1.5}


def synthetic(diverged: bool = False, offset: float = 0.1) -> Rollout:
    """3 robots, 4 steps at t = 0.5, 1, 1.5, 2 s, t_on = 0: the window [t_on + 1 s, 2] holds the
    last three. In it robot 0 is ``offset`` above y_d, robot 1 ``offset`` below, robot 2 on it;
    the first step (outside the window) is far off and torques there are huge."""
    t = np.array([0.5, 1.0, 1.5, 2.0])
    y_d = np.stack([np.sin(t), np.cos(t)], -1)
    q = np.repeat(y_d[:, None, :], 3, axis=1) + np.array([offset, -offset, 0.0])[None, :, None]
    q[0] += 5.0
    applied = np.full((4, 3, 2), 3.0)
    applied[0] = 100.0
    applied[2, 1] = [-3.0, 3.0]
    saturated = np.zeros((4, 3), dtype=bool)
    saturated[0] = True
    saturated[3, 2] = True
    return Rollout(t=t, q=q, y_d=y_d, applied=applied, perturbation=np.zeros_like(applied), saturated=saturated,
                   diverged=diverged, t_on=0.0, duration=2.0, coupling=np.zeros((3, 3)))  # fmt: skip


def test_metrics_match_hand_computed_values():
    assert SETTLE == 1.0
    m = episode_metrics(synthetic())
    e_track = math.sqrt((0.01 + 0.01 + 0.0) / 3)  # per step and joint: robots' squared errors
    e_sync = math.sqrt((0.2**2 + 0.1**2 + 0.1**2) / 3)  # pairs (0,1), (0,2), (1,2)
    assert m["e_track"] == pytest.approx(e_track, rel=1e-12)
    assert m["e_sync"] == pytest.approx(e_sync, rel=1e-12)
    assert m["e_max"] == pytest.approx(0.1, rel=1e-12)  # the 5 rad step is outside the window
    assert m["u_rms"] == pytest.approx(3.0, rel=1e-12)
    assert m["saturated"] == pytest.approx(1 / 9, rel=1e-12)
    assert m["diverged"] is False
    assert m["J"] == pytest.approx(e_track + e_sync, rel=1e-12)
    assert list(m) == list(METRICS)


def test_J_is_capped_at_the_failure_cost_and_diverged_costs_it():
    big = episode_metrics(synthetic(offset=2.0))
    assert big["e_track"] > DIVERGED_COST and big["J"] == DIVERGED_COST and big["diverged"] is False
    div = episode_metrics(synthetic(diverged=True))
    assert div["diverged"] is True and div["J"] == DIVERGED_COST
    assert div["e_track"] == pytest.approx(episode_metrics(synthetic())["e_track"])  # raw metrics kept


def test_a_divergence_before_the_window_leaves_metrics_none():
    r = synthetic(diverged=True)
    r.t, r.q, r.y_d, r.applied, r.saturated = r.t[:1], r.q[:1], r.y_d[:1], r.applied[:1], r.saturated[:1]
    m = episode_metrics(r)
    assert all(m[k] is None for k in METRICS[:5])
    assert m["diverged"] is True and m["J"] == DIVERGED_COST


def test_records_are_exactly_reproducible_and_reference_beats_zero():
    a = evaluate_episode("reference", "nominal", 3, **SHORT)
    b = evaluate_episode("reference", "nominal", 3, **SHORT)
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b
    zero = evaluate_episode("zero", "nominal", 3, **SHORT)
    assert a["error"] is None and not a["diverged"]
    assert zero["u_rms"] == 0.0 and zero["J"] > 10 * a["J"]
    assert a["overrides"] == SHORT and a["policy"] == "reference" and a["seed"] == 3


@pytest.fixture
def policy_module(tmp_path, monkeypatch):
    """A module ``user_policies`` of policies that fail in different ways, importable by name."""
    (tmp_path / "user_policies.py").write_text(textwrap.dedent('''
        import numpy as np

        class _Policy:
            def __init__(self, env, bad):
                self.agents, self.bad, self.calls = list(env.possible_agents), bad, 0
            def reset(self, seed=None):
                self.calls = 0
            def act(self, obs):
                self.calls += 1
                if self.calls == 20 and self.bad == "raise":
                    raise RuntimeError("policy bug at step 20")
                value = np.nan if (self.calls == 20 and self.bad == "nan") else 0.0
                return {a: np.full(2, value, np.float32) for a in self.agents}

        def raises(env):
            return _Policy(env, "raise")

        def nan(env):
            return _Policy(env, "nan")

        def broken_factory(env):
            raise KeyError("no such gain")

        not_callable = 3
    '''))  # fmt: skip
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "user_policies"
    sys.modules.pop("user_policies", None)


@pytest.mark.parametrize(
    "factory, message",
    [("raises", "RuntimeError: policy bug at step 20"), ("nan", "robot_0"), ("broken_factory", "KeyError")],
)
def test_a_failing_policy_is_recorded_not_fatal(policy_module, factory, message):
    rec = evaluate_episode(f"{policy_module}:{factory}", "nominal", 0, **SHORT)
    assert message in rec["error"]
    assert rec["diverged"] is True and rec["J"] == DIVERGED_COST
    assert all(rec[k] is None for k in METRICS[:5])


def test_bad_policy_specs_say_what_is_wrong(policy_module):
    with pytest.raises(ValueError, match="built-in policies: reference, reference-no-eso, zero, pd, oracle"):
        load_policy("nope")
    with pytest.raises(ValueError, match=r"cannot import policy module 'no_such_module'.*ModuleNotFoundError"):
        load_policy("no_such_module:make")
    with pytest.raises(ValueError, match="'missing' in module 'user_policies' is not found"):
        load_policy(f"{policy_module}:missing")
    with pytest.raises(ValueError, match=r"not callable \(int\)"):
        load_policy(f"{policy_module}:not_callable")
    with pytest.raises(ValueError, match="unknown scenario preset 'papr'; valid presets: paper, nominal"):
        evaluate_episode("zero", "papr", 0)
    with pytest.raises(ValueError, match="metric window"):
        evaluate_episode("zero", "nominal", 0, duration=0.5)
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            evaluate_episode("zero", "nominal", seed, **SHORT)


def test_bad_arguments_are_one_line_and_exit_2(capsys):
    for argv, message in [
        (["--seed", "-1"], "seed must be an integer >= 0, got -1"),
        (["--scenario", "papr"], "unknown scenario preset 'papr'"),
        (["--duration", "0.5"], "metric window"),
    ]:
        full = ["evaluate", "--policy", "zero", "--scenario", "nominal", "--duration", "1.5", *argv]
        assert main(full) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("robosync evaluate: error: ") and message in err[0], err


README = Path(__file__).resolve().parents[1] / "README.md"
EXAMPLE = "`mypol.py`, in the working folder:"


def fenced_after(text: str, marker: str, kind: str) -> str:
    """The first fenced block of ``kind`` after the line ``marker``."""
    rest = text[text.index(marker) :]
    start = rest.index(f"```{kind}\n") + len(kind) + 4
    return rest[start : rest.index("```", start)]


def test_a_policy_in_the_working_folder_is_found(tmp_path):
    """The README's example as a user runs it: the installed ``robosync`` command beside
    ``mypol.py``, no PYTHONPATH, printing what the README shows."""
    command = Path(sys.executable).with_name("robosync")
    if not command.exists():
        pytest.skip(f"no installed robosync command beside {sys.executable}")
    text = README.read_text()
    (tmp_path / "mypol.py").write_text(fenced_after(text, EXAMPLE, "python"))
    shown = fenced_after(text, EXAMPLE, "console").splitlines()
    assert shown[0].startswith("$ robosync evaluate --policy mypol:make")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([str(command), *shown[0].split()[2:]], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == shown[1:]


def test_registry_names_and_privilege():
    assert set(BUILTIN) == {"reference", "reference-no-eso", "zero", "pd", "oracle", "tuned", "tuned-per-scenario",
                            "ppo-gains", "ppo-gains-lag", "ppo-torque", "ppo-residual", "adaptive", "tuned-v2",
                            "oracle-v2", "ppo-gains-v2", "adaptive-v2", "dagger-adaptive"}  # fmt: skip
    assert [n for n in BUILTIN if is_privileged(n)] == ["oracle", "oracle-v2"]
    for name in BUILTIN:
        assert callable(load_policy(name))
