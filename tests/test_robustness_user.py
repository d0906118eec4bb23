"""``robosync robustness --policy mypol:make`` for a user's policy: the README's ``mypol.py`` in the working
folder, a real Ctrl-C (SIGINT to the process group) in the middle of a sweep, and a resume that runs only
what is missing; the committed profiles go beside it without being run again."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from baselines.protocol.store import RESULTS, ResultStore
from baselines.robustness.axes import AXES
from baselines.robustness.command import COMMITTED, DURATION
from baselines.robustness.sweep import Sweep, run_sweep
from envs.robosync.suites import SUITES
from tests.test_evaluate import EXAMPLE, README, fenced_after

ROOT = Path(__file__).resolve().parents[1]
ARGV = ["robustness", "--policy", "mypol:make", "--axes", "delay,sensor-noise", "--levels", "3", "--seeds", "0-2",
        "--duration", "1.3", "--out", "rob", "--workers", "2"]  # fmt: skip
"""two worker processes, as the default on two cores: the Ctrl-C reaches them too"""
EPISODES = 3 + 5 * 3
"""the reference's nominal level (3 seeds); mypol's nominal level and 2 axes x 2 levels (3 seeds each)"""


def robustness(cwd: Path, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the working folder is importable through python -m
    return subprocess.Popen([sys.executable, "-m", "baselines.cli", *ARGV], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)  # fmt: skip


def stored(cwd: Path) -> int:
    path = cwd / "rob" / RESULTS
    return len(path.read_text().splitlines()) if path.exists() else 0


@pytest.mark.slow
def test_a_ctrl_c_stops_a_user_sweep_and_a_rerun_finishes_only_what_is_missing(tmp_path):
    (tmp_path / "mypol.py").write_text(fenced_after(README.read_text(), EXAMPLE, "python"))
    run = robustness(tmp_path, start_new_session=True)
    deadline = time.monotonic() + 240
    while stored(tmp_path) < 4 and run.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert run.poll() is None, run.communicate()
    os.killpg(run.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole foreground group
    _, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    assert "interrupted: finished episodes are in rob/results.jsonl; re-run to resume" in err
    done = stored(tmp_path)
    assert 4 <= done < EPISODES
    again = robustness(tmp_path)
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert f"evaluated {EPISODES - done} episode(s)" in out and stored(tmp_path) == EPISODES
    summary = json.loads((tmp_path / "rob" / "robustness.json").read_text())
    mine = next(e for e in summary["entries"] if e["policy"] == "mypol:make")
    assert set(mine["axes"]) == {"delay", "sensor-noise"} and mine["command"].startswith(
        "robosync robustness --policy mypol:make --suite v0 --scenarios nominal --axes sensor-noise,delay")
    last = robustness(tmp_path)
    assert "evaluated 0 episode(s)" in last.communicate(timeout=300)[0]


def test_the_committed_profiles_go_beside_a_user_policy_without_being_run(tmp_path):
    """The committed sweep's axes (what ``--policy mypol:make --policy tuned,adaptive --axes ...`` runs) find every
    episode of the committed built-ins in the committed store: nothing of theirs is evaluated again. The committed
    profiles have every axis, so the default ``--axes`` re-uses them all."""
    committed = [a["name"] for a in json.loads(COMMITTED.with_name("robustness.json").read_text())["axes"]]
    assert committed == list(AXES)
    sweep = Sweep(SUITES["v0"], ("nominal",), tuple(AXES[a] for a in committed), None, (0, 1, 2, 3, 4), DURATION)
    done = run_sweep(sweep, ["reference", "tuned", "adaptive"], ResultStore(tmp_path / RESULTS), reuse=COMMITTED)
    per_policy = len(sweep.points()) * len(sweep.seeds)
    assert done["evaluated"] == 0 and done["reused"] == 3 * per_policy
