"""Golden rollouts: behaviour is pinned by checksums, and a change of behaviour needs a version bump.

A few short episodes of every scenario of suite v0 (plus three variants that bring a switch-on,
a perturbation, a parameter change and random disturbances inside the short window) under every
built-in policy, two seeds each, are recorded through the documented API only
(``baselines.protocol.rollout.rollout`` and the policy interface) and reduced to sha256 checksums of the
true positions ``q``, the applied torques, the observations and the commanded actions (whole
episode, and per eighth of it to say where a change starts), with the final ``q`` kept as
numbers to say how large a change is. ``golden_rollouts.json`` stores them with the versions
they were made under (``ENV_VERSION``, the suite's and each policy's ``version``, and
``SCORING_VERSION`` for a few episodes' metrics).

A checksum that differs while the versions are unchanged fails: the behaviour changed without a
version bump, and the leaderboard would silently re-use results of the old behaviour. After an
intended change, bump the version it belongs to and regenerate:

    python tests/test_golden.py --regenerate
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from extras import with_rl_marks

from baselines.protocol.episodes import episode_metrics
from baselines.protocol.policies import BUILTIN, load_policy
from baselines.protocol.rollout import rollout
from baselines.protocol.scoring import SCORING_VERSION
from envs import robosync_v0
from envs.robosync.episode import ParameterChange, Perturbation, RandomPerturbations
from envs.robosync.suites import ENV_VERSION, SUITES

GOLDEN = Path(__file__).with_name("golden_rollouts.json")
REGENERATE = "python tests/test_golden.py --regenerate"
SUITE = SUITES["v0"]
DURATION = 0.4
"""[s] of every golden episode (400 control steps)"""
SEEDS = (0, 1)
CHUNKS = 8
VARIANTS = {
    "paper+step": ("paper", {"perturbations": (Perturbation("step", start=0.2, stop=0.3, amplitude=(10.0, 10.0)),)}),
    "payload+change": ("payload", {"parameter_changes": (ParameterChange(0.2, "m2", 1.5),)}),
    "disturbance+early": (
        "disturbance",
        {"perturbations": (RandomPerturbations(count=6, max_amplitude=10.0, horizon=0.4, max_length=0.2),)},
    ),
}
"""name -> (suite scenario, overrides): events the preset puts after the golden window"""
METRIC_CASES = (("reference", "nominal", 0), ("pd", "disturbance", 1), ("oracle", "saturated", 0))
METRIC_DURATION = 1.5
"""[s]: a metric window [1, 1.5] s after a switch-on at t = 0"""


def scenario_cases() -> dict[str, tuple[str, dict]]:
    cases = {name: (name, {}) for name in SUITE.names}
    cases.update(VARIANTS)
    return cases


def make_env(scenario: str, overrides: dict, duration: float):
    """The suite's scenario, shortened to ``duration``; a later switch-on moves to 0.1 s."""
    sc = SUITE.scenario(scenario, **overrides)
    return robosync_v0.parallel_env(sc.with_overrides(duration=duration, t_on=min(sc.t_on, 0.1)))


class Recorder:
    """Wraps a policy and keeps what it saw and commanded, in the env's agent order."""

    def __init__(self, policy, agents: list[str]):
        self.policy, self.agents = policy, agents
        self.observations, self.actions = [], []

    def reset(self, seed=None) -> None:
        self.policy.reset(seed=seed)

    def act(self, observations: dict) -> dict:
        self.observations.append(np.concatenate([np.asarray(observations[a]) for a in self.agents]))
        actions = self.policy.act(observations)
        self.actions.append(np.concatenate([np.asarray(actions[a]) for a in self.agents]))
        return actions


def checksum(arr: np.ndarray) -> str:
    arr = np.ascontiguousarray(arr)
    return hashlib.sha256(f"{arr.dtype.str}{arr.shape}".encode() + arr.tobytes()).hexdigest()


def fingerprint(arr: np.ndarray) -> dict:
    """sha256 of the whole array and 12-digit prefixes of its eighths along time."""
    return {"sha256": checksum(arr), "chunks": [checksum(c)[:12] for c in np.array_split(arr, CHUNKS)]}


def record_case(policy: str, scenario: str, overrides: dict, seed: int) -> dict:
    env = make_env(scenario, overrides, DURATION)
    rec = Recorder(load_policy(policy)(env), list(env.possible_agents))
    r = rollout(env, rec, seed)
    env.close()
    arrays = {"q": r.q, "applied": r.applied, "observations": np.array(rec.observations),
              "actions": np.array(rec.actions)}  # fmt: skip
    return {"arrays": {k: fingerprint(v) for k, v in arrays.items()}, "q_final": r.q[-1].ravel().tolist()}


def metric_case(policy: str, scenario: str, seed: int) -> dict:
    env = make_env(scenario, {}, METRIC_DURATION)
    r = rollout(env, load_policy(policy)(env), seed)
    env.close()
    return episode_metrics(r)


def versions(policy: str) -> dict:
    return {"env": ENV_VERSION, "suite": f"{SUITE.name}/{SUITE.version}", "policy": BUILTIN[policy].version}


def generate() -> dict:
    cases = scenario_cases()
    golden = {
        "about": f"checksums of short episodes; regenerate with `{REGENERATE}` after a version bump",
        "duration": DURATION,
        "seeds": list(SEEDS),
        "policies": {},
        "metrics": [],
    }
    for policy in BUILTIN:
        golden["policies"][policy] = {
            "versions": versions(policy),
            "episodes": {
                f"{name}/{seed}": record_case(policy, sc, ov, seed)
                for name, (sc, ov) in cases.items()
                for seed in SEEDS
            },  # fmt: skip
        }
    for policy, scenario, seed in METRIC_CASES:
        golden["metrics"].append({"policy": policy, "scenario": scenario, "seed": seed, "duration": METRIC_DURATION,
                                  "versions": {**versions(policy), "scoring": SCORING_VERSION},
                                  "metrics": metric_case(policy, scenario, seed)})  # fmt: skip
    return golden


def load_golden() -> dict:
    return json.loads(GOLDEN.read_text())


def differences(stored: dict, now: dict) -> list[str]:
    """What differs between two recorded episodes, first chunk and final-q size of change."""
    out = []
    for name, fp in stored["arrays"].items():
        if fp["sha256"] != now["arrays"][name]["sha256"]:
            first = next((i for i, (a, b) in enumerate(zip(fp["chunks"], now["arrays"][name]["chunks"])) if a != b), 0)
            out.append(f"{name} from step {first * 400 // CHUNKS}")
    if out:
        dq = np.max(np.abs(np.array(stored["q_final"]) - np.array(now["q_final"])))
        out.append(f"max |final q change| {dq:.3g} rad")
    return out


@pytest.fixture(scope="module")
def golden() -> dict:
    assert GOLDEN.exists(), f"{GOLDEN.name} is missing; create it with `{REGENERATE}`"
    return load_golden()


def test_golden_covers_every_builtin_policy_and_suite_scenario(golden):
    assert sorted(golden["policies"]) == sorted(BUILTIN), f"built-in policies changed; {REGENERATE}"
    want = sorted(f"{name}/{seed}" for name in scenario_cases() for seed in SEEDS)
    for policy, entry in golden["policies"].items():
        assert sorted(entry["episodes"]) == want, f"{policy}: the golden scenarios changed; {REGENERATE}"


@pytest.mark.parametrize("policy", with_rl_marks(BUILTIN))
def test_behaviour_matches_the_golden_rollouts(golden, policy):
    entry = golden["policies"][policy]
    if entry["versions"] != versions(policy):
        pytest.fail(f"{policy}: golden rollouts made under versions {entry['versions']}, the code is at "
                    f"{versions(policy)}; regenerate them with `{REGENERATE}`")  # fmt: skip
    changed = []
    for name, (scenario, overrides) in scenario_cases().items():
        for seed in SEEDS:
            diff = differences(entry["episodes"][f"{name}/{seed}"], record_case(policy, scenario, overrides, seed))
            if diff:
                changed.append(f"{policy} on {name} seed {seed}: {', '.join(diff)}")
    assert not changed, (
        f"behaviour changed without a version bump ({len(changed)} episode(s)):\n  " + "\n  ".join(changed) + "\n"
        f"If intended: bump ENV_VERSION (envs/robosync/suites.py) for an env change, SUITES['{SUITE.name}'].version "
        f"for a scenario change, or BUILTIN['{policy}'].version (baselines/policies.py) for a policy change; "
        f"then regenerate with `{REGENERATE}`"
    )


@pytest.mark.parametrize("index", range(len(METRIC_CASES)))
def test_episode_metrics_match_the_golden_ones(golden, index):
    case = golden["metrics"][index]
    want = {**versions(case["policy"]), "scoring": SCORING_VERSION}
    if case["versions"] != want:
        pytest.fail(f"golden metrics made under versions {case['versions']}, the code is at {want}; `{REGENERATE}`")
    now = metric_case(case["policy"], case["scenario"], case["seed"])
    assert now == case["metrics"], (
        f"{case['policy']} on {case['scenario']} seed {case['seed']}: the episode metrics changed without a "
        f"version bump: stored {case['metrics']}, now {now}. If intended, bump SCORING_VERSION "
        f"(baselines/scoring.py) for a scoring change (or the env's, suite's or policy's version); then `{REGENERATE}`"
    )


def test_a_changed_behaviour_is_caught(golden):
    """The comparison can fail: a policy that commands slightly more torque differs from step 0 on."""
    stored = golden["policies"]["zero"]["episodes"]["nominal/0"]
    env = make_env("nominal", {}, DURATION)
    inner = load_policy("zero")(env)

    class Nudged:
        def reset(self, seed=None):
            inner.reset(seed=seed)

        def act(self, obs):
            return {a: u + np.float32(1e-3) for a, u in inner.act(obs).items()}

    rec = Recorder(Nudged(), list(env.possible_agents))
    r = rollout(env, rec, 0)
    now = {"arrays": {"q": fingerprint(r.q)}, "q_final": r.q[-1].ravel().tolist()}
    assert differences({"arrays": {"q": stored["arrays"]["q"]}, "q_final": stored["q_final"]}, now)[0] == (
        "q from step 0"
    )


def dump(golden: dict) -> str:
    """JSON with one line per episode (readable diffs, a fifth of the indented size)."""
    compact = lambda v: json.dumps(v, separators=(",", ":"))  # noqa: E731
    policies = ",\n".join(
        f' {json.dumps(p)}: {{"versions": {compact(e["versions"])}, "episodes": {{\n'
        + ",\n".join(f"  {json.dumps(k)}: {compact(v)}" for k, v in e["episodes"].items())
        + "}}"
        for p, e in golden["policies"].items()
    )
    head = {k: v for k, v in golden.items() if k not in ("policies", "metrics")}
    metrics = ",\n".join(f" {compact(m)}" for m in golden["metrics"])
    text = json.dumps(head, indent=1)[:-2] + f',\n "policies": {{\n{policies}}},\n "metrics": [\n{metrics}]\n}}\n'
    assert json.loads(text) == golden
    return text


def main(argv: list[str]) -> int:
    if argv != ["--regenerate"]:
        print(f"usage: {REGENERATE}", file=sys.stderr)
        return 2
    tmp = GOLDEN.with_name(f".{GOLDEN.name}.tmp")
    tmp.write_text(dump(generate()))
    os.replace(tmp, GOLDEN)
    print(f"wrote {GOLDEN}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
