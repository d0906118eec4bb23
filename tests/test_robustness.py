"""``robosync robustness``: the axes, the score, resume after an interrupt, bad input, a known weakness, the page,
and the reference's delay axis against ``docs/delay.json``."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from baselines import delay
from baselines.cli import main
from baselines.protocol.store import RESULTS, ResultStore
from baselines.robustness.axes import AXES, chosen_levels
from baselines.robustness.report import applies, breaking_level, summarize, to_html, to_markdown
from baselines.robustness.scoring import FAIL_J, HOLD_FACTOR, axis_score
from baselines.robustness.sweep import Sweep, run_sweep
from envs.robosync.actuator import SERVO_DRIVE, Actuator
from envs.robosync.scenario import Scenario
from envs.robosync.suites import SUITES
from tests.test_docs import NUMBER, QUOTING, agrees

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = next((p for p in (shutil.which("chromium"), "/usr/bin/chromium") if p and Path(p).exists()), None)


def level(J: float, diverged: int = 0, **more) -> dict:
    return {"J": {"a": J, **more}, "diverged": diverged}


# --- the score ---------------------------------------------------------------------------------
def test_the_score_is_the_fraction_of_levels_past_nominal_that_hold():
    flat = [level(0.01)] * 8
    assert axis_score(flat) == {"score": 1.0, "breaks_at": None, "holds": [True] * 8}
    cliff = [level(0.01)] * 4 + [level(0.5)] * 4  # the loop holds, then breaks
    assert axis_score(cliff)["score"] == 3 / 7 and axis_score(cliff)["breaks_at"] == 4
    assert axis_score([level(0.01), level(0.5)] + [level(0.01)] * 2)["score"] == 2 / 3  # a level, not the first break


def test_the_factor_is_inclusive_and_relative_to_the_policy_own_nominal():
    nominal = 0.2  # a poor policy is judged against its own nominal J, not the reference's
    at, past = HOLD_FACTOR * nominal, HOLD_FACTOR * nominal * 1.0001
    assert axis_score([level(nominal), level(at)])["score"] == 1.0
    assert axis_score([level(nominal), level(past)])["score"] == 0.0


def test_a_diverged_episode_or_half_the_failure_cost_fails_its_level_whatever_the_factor():
    assert axis_score([level(0.3), level(0.3, diverged=1)]) == {"score": 0.0, "breaks_at": 1, "holds": [True, False]}
    assert axis_score([level(0.3), level(FAIL_J)])["holds"] == [True, False]  # within 2x, but at half the cap
    assert axis_score([level(0.3, diverged=2), level(0.3)])["breaks_at"] == 0  # broken at nominal already
    assert axis_score([level(0.8), level(0.8)]) == {"score": 0.0, "breaks_at": 0, "holds": [False, False]}


def test_a_policy_better_than_the_reference_holds_within_the_factor_of_the_reference_nominal_J():
    tight = [level(0.0001), level(0.0005), level(0.0021)]
    assert axis_score(tight)["holds"] == [True, False, False]  # against its own nominal J alone
    assert axis_score(tight, floor={"a": 0.001})["holds"] == [True, True, False]
    assert axis_score([level(0.01), level(0.03)], floor={"a": 0.001})["holds"] == [True, False]  # worse: its own


def test_every_scenario_must_hold():
    curve = [level(0.01, b=0.01), level(0.015, b=0.03)]  # a holds, b does not
    assert axis_score(curve)["score"] == 0.0


def test_a_curve_needs_two_levels():
    with pytest.raises(ValueError, match="the nominal level and at least one more, got 1"):
        axis_score([level(0.01)])


# --- the axes ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nominal", "noisy", "disturbance"])
def test_every_axis_first_level_is_the_scenario_itself(name):
    sc = Scenario.preset(name)
    for axis in AXES.values():
        assert axis.scenario(sc, axis.levels[0]) == sc, axis.name


def test_the_axes_change_what_they_name():
    sc = Scenario.preset("noisy")
    assert AXES["mass"].scenario(sc, 0.5).robots[0].m2 == sc.robots[0].m2 * 0.5
    assert AXES["inertia"].scenario(sc, 4.0).robots[1].I1 == sc.robots[1].I1 * 4.0
    assert AXES["friction"].scenario(sc, 2.0).robots[2].Bv == tuple(2 * b for b in sc.robots[2].Bv)
    assert AXES["sensor-noise"].scenario(sc, 1e-4).sensor_noise == pytest.approx(2**0.5 * 1e-4)
    assert AXES["encoder"].scenario(sc, 16).encoder_resolution == 2**14  # the preset's own is coarser
    assert AXES["encoder"].scenario(sc, 10).encoder_resolution == 2**10
    assert AXES["delay"].scenario(Scenario.preset("delayed"), 3).sensor_delay_steps == 5
    noisy_torque = AXES["torque-noise"].scenario(sc, 2.0)
    assert [(p.kind, p.amplitude, p.robots) for p in noisy_torque.perturbations] == [
        ("random", (2.0, 2.0), (i,)) for i in range(4)]  # fmt: skip
    bandwidth = AXES["actuator-bandwidth"]
    assert bandwidth.scenario(sc, 100.0).actuator == Actuator(bandwidth=100.0)
    servo = sc.with_overrides(actuator=SERVO_DRIVE)  # 1 kHz of its own, ripple and noise kept
    assert bandwidth.scenario(servo, 2000.0).actuator == SERVO_DRIVE
    assert bandwidth.scenario(servo, 100.0).actuator == dataclasses.replace(SERVO_DRIVE, bandwidth=100.0)


def test_chosen_levels_keep_the_nominal_and_the_last():
    for axis in AXES.values():
        for n in range(2, len(axis.levels) + 1):
            levels = chosen_levels(axis, n)
            assert len(set(levels)) == n and levels[0] == axis.levels[0] and levels[-1] == axis.levels[-1]


# --- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("argv", "message"), [
    (["--axes", "mass,wind"], "--axes: unknown axis 'wind'; valid axes: mass, mass-light, inertia, friction, "
                              "sensor-noise, encoder, delay, torque-noise"),
    (["--levels", "1"], "--levels must be an integer from 2 (the nominal level and one more) to 8"),
    (["--levels", "9"], "--levels must be an integer from 2 (the nominal level and one more) to 8"),
    (["--duration", "soon"], "--duration must be a number of seconds > 0 or 'full', got 'soon'"),
    (["--scenarios", "windy"], "unknown scenario 'windy'; suite v0 scenarios: paper, nominal"),
    (["--policy", "nope"], "unknown policy 'nope'; built-in policies: reference"),
    (["--duration", "0.5"], "the metric window [t_on + 1.0 s, duration]"),
])  # fmt: skip
def test_bad_input_is_named(argv, message, capsys, tmp_path):
    assert main(["robustness", "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not (tmp_path / "out").exists()


# --- running -----------------------------------------------------------------------------------
def tiny(*axes: str, levels: int = 2, seeds=(0, 1), duration: float = 1.3) -> Sweep:
    return Sweep(SUITES["v0"], ("nominal",), tuple(AXES[a] for a in axes), levels, seeds, duration)


class Interrupt:
    """Raise KeyboardInterrupt once ``after`` records were stored, as a Ctrl-C would."""

    def __init__(self, after: int):
        self.after, self.seen = after, 0

    def __call__(self, record):
        self.seen += 1
        if self.seen == self.after:
            raise KeyboardInterrupt


def test_an_interrupted_sweep_resumes_without_rework_and_gives_the_same_result(tmp_path):
    """``pd`` runs per step (it has no batched form), as a user's policy does: one task per seed, so the
    interrupt falls between stored episodes."""
    sweep = tiny("sensor-noise", "delay")
    per_step = "pd"
    whole = run_sweep(sweep, ["reference", per_step], ResultStore(tmp_path / "whole" / RESULTS),
                      full=lambda p: p == per_step)  # fmt: skip
    assert whole["evaluated"] == 2 + 3 * 2  # the reference's nominal level; pd's nominal and two levels
    store = ResultStore(tmp_path / "cut" / RESULTS)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(sweep, ["reference", per_step], store, on_record=Interrupt(5), full=lambda p: p == per_step)
    assert len(store.load()) == 5
    again = run_sweep(sweep, ["reference", per_step], store, full=lambda p: p == per_step)
    assert again["evaluated"] == 3  # only what was missing
    drop = lambda done: {k: {f: v for f, v in r.items() if f != "wall_s"} for k, r in done["records"].items()}  # noqa: E731
    assert drop(again) == drop(whole)
    assert summarize(sweep, again["records"], again["policies"]) == summarize(sweep, whole["records"],
                                                                               whole["policies"])  # fmt: skip
    assert run_sweep(sweep, ["reference", per_step], store, full=lambda p: p == per_step)["evaluated"] == 0


def test_a_changed_axis_version_is_evaluated_again_and_replaces_the_old_records(tmp_path, monkeypatch):
    import dataclasses

    from baselines.robustness import axes

    store = ResultStore(tmp_path / RESULTS)
    sweep = tiny("delay", seeds=(0,))
    run_sweep(sweep, ["zero"], store)
    bumped = dataclasses.replace(AXES["delay"], version=AXES["delay"].version + 1)
    monkeypatch.setitem(axes.AXES, "delay", bumped)
    done = run_sweep(dataclasses.replace(sweep, axes=(bumped,)), ["zero"], store)
    assert done["evaluated"] == 1  # the delayed level; the nominal level's records are the same
    versions = sorted(r["scenario_version"] for r in store.load() if r["policy"] == "zero")
    assert len(versions) == 2 and versions[1].endswith(f"-delay.v{bumped.version}@20")


def test_zero_torque_stands_every_sensor_axis_and_a_stiff_pd_breaks_on_sensor_noise(tmp_path):
    """The zero policy never reads its sensors: its J is the same at every level of a sensor axis, bit for
    bit, but it costs more than half the failure cost at nominal already, so it breaks there and scores 0. A PD with 6x the gains (Kp 1600, Kd 80) on finite-difference velocities is 3x better
    than pd at nominal and breaks a level earlier: at 5e-4 rad of noise, which pd stands."""
    sweep = tiny("sensor-noise", "encoder", levels=3, seeds=(0,), duration=2.0)
    assert sweep.levels_of(AXES["sensor-noise"]) == (0.0, 5e-4, 5e-3)
    stiff = "tests.test_robustness:stiff_pd"
    done = run_sweep(sweep, ["reference", "zero", "pd", stiff], ResultStore(tmp_path / RESULTS))
    summary = {e["policy"]: e for e in summarize(sweep, done["records"], done["policies"])["entries"]}
    zero = summary["zero"]["axes"]
    assert zero["sensor-noise"]["score"] == zero["encoder"]["score"] == 0.0
    assert zero["sensor-noise"]["breaks_at"] == 0 and min(zero["sensor-noise"]["J"][0].values()) >= FAIL_J
    assert len({json.dumps(c) for c in zero["sensor-noise"]["J"]}) == 1
    assert summary[stiff]["nominal_J_rel"] < summary["pd"]["nominal_J_rel"] / 2
    assert (
        summary[stiff]["axes"]["sensor-noise"]["breaks_at"] == 1
        and summary[stiff]["axes"]["sensor-noise"]["score"] == 0
    )
    assert summary["pd"]["axes"]["sensor-noise"]["breaks_at"] == 2
    assert summary["reference"]["axes"]["sensor-noise"]["J_rel"][0] == 1.0


def stiff_pd(env):
    from agents.classical import make_pd

    return make_pd(env, Kp=1600.0, Kd=80.0)


def networkless_pd(env):
    """``pd``, refusing a scenario with a network as the learned torque policies do (a ValueError when built)."""
    from agents.classical import make_pd
    from agents.reference import scenario_of

    if np.asarray(scenario_of(env).senders).size:
        raise ValueError("networkless_pd reads every robot's own measurement; it has no model of a network")
    return make_pd(env)


def broken_on_a_network(env):
    """``pd``, crashing (a RuntimeError, not a refusal) on a scenario with a network."""
    from agents.classical import make_pd
    from agents.reference import scenario_of

    if np.asarray(scenario_of(env).senders).size:
        raise RuntimeError("a bug")
    return make_pd(env)


def test_an_axis_a_policy_refuses_is_not_applicable_not_a_failure_and_the_overall_is_over_the_others(tmp_path):
    """A ValueError when the policy is built on an axis's scenario makes the axis n/a: nothing of it is run or
    stored, its score is None with the message as the reason, the overall is over the axes the policy runs,
    and the tables say so; a policy that crashes on the same axis fails it (scores 0)."""
    sweep = tiny("delay", "latency", seeds=(0,))
    store = ResultStore(tmp_path / RESULTS)
    refuses, crashes = "tests.test_robustness:networkless_pd", "tests.test_robustness:broken_on_a_network"
    done = run_sweep(sweep, ["reference", refuses, crashes], store)
    assert done["not_applicable"] == {refuses: {"latency": "networkless_pd reads every robot's own measurement; it "
                                                "has no model of a network"}}  # fmt: skip
    assert not [r for r in store.load() if r["policy"] == refuses and r["overrides"].get("axis") == "latency"]
    summary = summarize(sweep, done["records"], done["policies"], done["not_applicable"])
    e = {x["policy"]: x for x in summary["entries"]}
    assert e[refuses]["axes"]["latency"] == {"score": None, "not_applicable": done["not_applicable"][refuses]["latency"]}
    assert e[refuses]["axes_scored"] == 1 and e[refuses]["overall"] == e[refuses]["axes"]["delay"]["score"]
    assert e[crashes]["axes"]["latency"]["score"] == 0.0 and e[crashes]["axes"]["latency"]["diverged"] == [0, 1]
    assert e[crashes]["axes_scored"] == 2
    md = to_markdown(summary)
    assert f"| {refuses} | {e[refuses]['overall']:.3g} (1 of 2 axes) |" in md and "| n/a |" in md
    assert f"- {refuses}, latency: networkless_pd reads" in md
    text = to_html(summary, b"\x89PNG")
    assert text.count('<td class="na"') == 1 and "not applicable: networkless_pd reads" in text
    again = run_sweep(sweep, ["reference", refuses, crashes], store)  # resumes: nothing to run, the same verdict
    assert again["evaluated"] == 0 and again["not_applicable"] == done["not_applicable"]


def test_the_learned_torque_and_gains_policies_refuse_a_network_and_the_controllers_run_it():
    from baselines.protocol.policies import load_policy
    from baselines.robustness.sweep import refusal

    base = Scenario.preset("nominal").with_overrides(duration=1.3)
    networked = AXES["latency"].scenario(base, 1)
    for name in ("reference", "adaptive", "tuned"):
        assert refusal(load_policy(name), networked, 0) is None
    for name in ("ppo-torque",):  # the torque features; ppo-gains and ppo-residual read what each robot received
        assert refusal(load_policy(name), base, 0) is None
        assert "network" in refusal(load_policy(name), networked, 0)


def test_the_command_writes_its_outputs_and_resumes(tmp_path, capsys):
    out = tmp_path / "rob"
    argv = ["robustness", "--policy", "zero", "--axes", "delay,torque-noise", "--levels", "2", "--seeds", "0",
            "--duration", "1.3", "--out", str(out), "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "| zero |" in first and "evaluated 4 episode(s)" in first
    for name in ("robustness.json", "robustness.md", "robustness.png", "robustness.html", RESULTS):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "robustness.json").read_text())
    assert [e["policy"] for e in summary["entries"]] == ["zero"]  # the reference ran at its nominal level only
    assert summary["entries"][0]["command"].startswith("robosync robustness --policy zero --suite v0")
    assert main(argv) == 0 and "evaluated 0 episode(s)" in capsys.readouterr().out


# --- the page ----------------------------------------------------------------------------------
def page_summary() -> dict:
    entry = lambda p, breaks: {"policy": p, "version": "v1", "privileged": False, "scenario_aware": False,  # noqa: E731
                               "nominal_J_rel": 1.0, "overall": 0.5, "axes_scored": 1,
                               "command": f"robosync robustness --policy {p}",
                               "axes": {"delay": {"score": 0.5, "breaks_at": breaks, "breaks_at_level": 3,
                                                  "holds": [True, True, False], "J_rel": [1.0, 0.9, 200.0],
                                                  "J": [{"nominal": 0.003}] * 3, "diverged": [0, 0, 1]}}}  # fmt: skip
    return {"robustness_scoring_version": 2, "env_version": 0, "hold_factor": 2.0, "fail_J": 0.5, "suite": "v0",
            "suite_version": 1, "scenarios": ["nominal"], "seeds": [0], "duration": 4.0, "levels": 3,
            "axes": [{"name": "delay", "version": 1, "unit": "step", "what": "steps", "levels": [0, 2, 3],
                      "labels": ["0", "2", "3"]}], "reference_nominal_J": {"nominal": 0.003},
            "entries": [entry("reference", 2), entry("my:pol", 2)], "not_yet_axes": {"bandwidth": "not modelled"}}  # fmt: skip


def test_the_page_is_self_contained_and_its_links_resolve():
    text = to_html(page_summary(), b"\x89PNG")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)|@import|url\(""", text)
    ids = set(re.findall(r'id="([^"]+)"', text))
    anchors = re.findall(r'href="#([^"]+)"', text)
    assert anchors and set(anchors) <= ids
    assert text.count("<svg") == 2 and "data-my-pol" in ids and "command-my-pol" in ids


COMMITTED = ROOT / "baselines/results/robustness/robustness.html"
COMMITTED_V2 = ROOT / "baselines/results/robustness-v2/robustness.html"
"""the committed profiles of suite v2's ``nominal`` (the v2 board's rows, every axis)"""


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium to render the page (Debian: apt-get install chromium)")
@pytest.mark.parametrize("page", [COMMITTED, COMMITTED_V2], ids=["v0", "v2"])
def test_chromium_renders_the_committed_page_with_a_curve_per_axis_and_policy(tmp_path, page):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", page.as_uri()]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    dom = done.stdout
    summary = json.loads(page.with_suffix(".json").read_text())
    rows = re.findall(r'<tr data-policy="([^"]+)"', dom)
    assert rows == [e["policy"] for e in summary["entries"]] and len(rows) >= 3
    runs = sum(applies(e, a["name"]) for e in summary["entries"] for a in summary["axes"])
    assert runs > len(summary["entries"]) * 8  # every policy on the first eight axes, some on more
    assert dom.count('<svg class="curve"') == runs  # one curve per axis a policy runs, n/a where it cannot
    assert dom.count('<td class="na"') == len(rows) * len(summary["axes"]) - runs
    listed = re.search(r'<ul id="not-applicable">(.*?)</ul>', dom, re.S)
    assert (listed is not None) == (runs < len(rows) * len(summary["axes"]))
    assert set(re.findall(r'href="#([^"]+)"', dom)) <= set(re.findall(r'id="([^"]+)"', dom))


# --- the delay axis is robosync delay's sweep ----------------------------------------------------
@pytest.mark.slow
def test_the_reference_delay_axis_reproduces_docs_delay_json(tmp_path):
    """``docs/delay.json`` (the figure of docs/choices.md: nominal, dev seeds, 10 s) from the robustness
    sweep's records, digit for digit; ``noisy`` the same way is in ``robosync delay``'s own path."""
    table = json.loads((ROOT / "docs/delay.json").read_text())
    assert list(AXES["delay"].levels) == [row["delay_steps"] for row in table["rows"]]
    sweep = Sweep(SUITES["v0"], ("nominal",), (AXES["delay"],), None, tuple(table["seeds"]), None)
    done = run_sweep(sweep, ["reference"], ResultStore(tmp_path / RESULTS))
    curve = {e["policy"]: e for e in summarize(sweep, done["records"], done["policies"])["entries"]}["reference"]
    J = [c["nominal"] for c in curve["axes"]["delay"]["J"]]
    assert J == [row["J"]["nominal"] for row in table["rows"]]
    assert curve["axes"]["delay"]["diverged"] == [row["diverged"]["nominal"] for row in table["rows"]]
    assert curve["axes"]["delay"]["breaks_at_level"] == 3


@pytest.mark.slow
def test_the_committed_v2_profiles_reproduce(tmp_path):
    """Cells of the committed v2 profiles evaluated again, bit for bit: the reference and ``tuned-v2`` on v2's
    ``nominal`` at three of the latency axis's levels (the nominal, 10 and 80 steps), seed 0, 4 s."""
    assert chosen_levels(AXES["latency"], 3) == (0, 10, 80)
    sweep = Sweep(SUITES["v2"], ("nominal",), (AXES["latency"],), 3, (0,), 4.0)
    run_sweep(sweep, ["reference", "tuned-v2"], ResultStore(tmp_path / RESULTS))
    key = lambda r: (r["policy"], r["policy_version"], r["scenario_version"], r["seed"])  # noqa: E731
    lines = (COMMITTED_V2.parent / RESULTS).read_text().splitlines()
    committed = {key(r): r for r in map(json.loads, lines)}
    fresh = [json.loads(line) for line in (tmp_path / RESULTS).read_text().splitlines()]
    assert len(fresh) == 6 and {r["policy"] for r in fresh} == {"reference", "tuned-v2"}
    assert [r["J"] for r in fresh] == [committed[key(r)]["J"] for r in fresh]
    assert [r["e_max"] for r in fresh] == [committed[key(r)]["e_max"] for r in fresh]


def test_robosync_delay_runs_through_the_delay_axis():
    assert delay.sweep("zero", ["nominal"], [0, 2], [0], duration=1.3)["rows"][1]["delay_steps"] == 2


@pytest.mark.parametrize("folder", ["robustness", "robustness-v2"])
def test_the_docs_quote_the_committed_table(folder):
    """docs/robustness.md shows each committed sweep's score table (v0's and v2's nominal), line for line."""
    committed = (ROOT / "baselines/results" / folder / "robustness.md").read_text()
    table = [line for line in committed.split("\n## Levels")[0].splitlines() if line.startswith("|")]
    docs = (ROOT / "docs/robustness.md").read_text().splitlines()
    assert len(table) >= 5 and all(line in docs for line in table)


BREAKING_MARK = "<!-- robustness: breaking levels -->"
"""the line right above a docs table of breaking levels quoted from the committed profiles"""


def test_the_docs_quote_the_committed_breaking_levels_of_every_axis():
    """docs/evaluation.md and docs/robustness.md state where ``adaptive`` and ``ppo-gains`` (and the other rows
    they quote) break on every committed axis: a table under ``BREAKING_MARK`` whose columns are the committed
    axes, in order, and whose cells are the committed breaking levels (``n/a`` where the policy cannot run the
    axis), so a new axis, a re-sweep or a stale number fails here."""
    summary = json.loads((ROOT / "baselines/results/robustness/robustness.json").read_text())
    entries = {e["policy"]: e for e in summary["entries"]}
    for page in ("docs/evaluation.md", "docs/robustness.md"):
        lines = (ROOT / page).read_text().splitlines()
        assert BREAKING_MARK in lines, f"{page}: no table of breaking levels under {BREAKING_MARK!r}"
        at = lines.index(BREAKING_MARK)
        header = [c.strip() for c in lines[at + 1].strip("|").split("|")]
        assert header == ["policy", *(f"{a['name']} [{a['unit']}]" for a in summary["axes"])], page
        rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[at + 3 :] if line.startswith("|")]
        rows = rows[: next((k for k, line in enumerate(lines[at + 3 :]) if not line.startswith("|")), len(rows))]
        assert {"adaptive", "ppo-gains"} <= {r[0].strip("`") for r in rows}, page
        for row in rows:
            e = entries[row[0].strip("`")]
            assert row[1:] == [breaking_level(summary, e, a) for a in summary["axes"]], f"{page}: {row[0]}"


PROFILES = ROOT / "baselines/results/robustness/robustness.md"
PROFILE_LINK = re.compile(rf"\[({NUMBER})\]\(([^)\s]*robustness/robustness\.md)(?: \"([^\"]*)\")?\)")
"""a number in the docs quoted from the committed profiles: a link to their robustness.md whose title names the
value, "policy/overall", "policy/J_rel" (nominal), "policy/AXIS/score" or "policy/AXIS/LEVEL" (J / J_ref at the
level of that label)"""


def profile_value(summary: dict, key: str) -> float:
    """The committed value a link title names (``PROFILE_LINK``)."""
    policy, *rest = key.split("/")
    e = {x["policy"]: x for x in summary["entries"]}[policy]
    if rest in (["overall"], ["J_rel"]):
        return e["overall"] if rest == ["overall"] else e["nominal_J_rel"]
    axis, what = rest
    if what == "score":
        return e["axes"][axis]["score"]
    labels = next(a for a in summary["axes"] if a["name"] == axis)["labels"]
    return e["axes"][axis]["J_rel"][labels.index(what)]


def test_every_number_the_docs_quote_from_the_committed_profiles_is_the_committed_one():
    summary = json.loads(PROFILES.with_suffix(".json").read_text())
    found, wrong = 0, []
    for page in QUOTING:
        for quoted, target, key in PROFILE_LINK.findall(page.read_text()):
            assert key, f'{page.name}: [{quoted}]({target}) names no value (a title such as "adaptive/delay/1")'
            assert (page.parent / target).resolve() == PROFILES, f"{page.name}: {target} is not the committed profiles"
            value = profile_value(summary, key)
            found += 1
            if not agrees(quoted, value):
                wrong.append(f"{page.name} {key}: {quoted} (committed: {value:.6g})")
    assert not wrong, "numbers quoted from the committed profiles differ from robustness.json:\n" + "\n".join(wrong)
    assert found >= 10  # docs/evaluation.md and docs/robustness.md quote the profiles through such links


def test_network_axes_add_to_the_scenarios_network():
    from envs.robosync.network import Network

    sc = Scenario.preset("ring16")
    for name in ("latency", "packet-loss", "link-failures"):
        assert AXES[name].scenario(sc, AXES[name].levels[0]) is sc  # level 0: the scenario itself, no network
    assert AXES["latency"].scenario(sc, 5).network == Network(latency_steps=5)
    lossy = sc.with_overrides(network=Network(latency_steps=3, loss=0.5))
    assert AXES["latency"].scenario(lossy, 5).network.latency_steps == 8
    assert AXES["packet-loss"].scenario(lossy, 0.5).network.loss == pytest.approx(0.75)
    failing = AXES["link-failures"].scenario(sc, 1.0).network
    assert (failing.failure_rate, failing.recovery_rate) == (1.0, 2.0)
