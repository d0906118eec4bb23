"""The leaderboard on Ray: the same store and board as the process pool's, and no episode lost when a worker dies.

The Ray tests (marked ``ray``) need the ``[ray]`` extra and skip without it; CI runs them in a venv
of their own (``pytest -m ray``) on a local Ray of 2 CPUs.
"""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

import baselines.leaderboard as lb
from baselines import distributed
from baselines.cli import main
from baselines.protocol.episodes import METRICS, evaluate_episode
from baselines.protocol.report import OUTPUTS

HAS_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAS_RAY, reason="needs the [ray] extra")

SHORT = {"duration": 1.5}
POLICIES = ["zero", "oracle"]  # with the reference: 3 policies, batched (oracle, reference) and per seed (zero)
SCENARIOS = ["nominal", "disturbance"]
SEEDS = (0, 1)

# the zero policy, whose factory kills its own worker process: the first time it is called anywhere, or always
KILLER = """
import os, signal
from pathlib import Path
from baselines.protocol.policies import load_policy

FOLDER = Path(__file__).parent

def first_call():
    try:
        os.close(os.open(FOLDER / "first", os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True

def make(env):
    if {always} or first_call():
        (FOLDER / f"killed-{{os.getpid()}}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return load_policy("zero")(env)
"""


@pytest.fixture(scope="module")
def ray_local():
    ray = distributed.connect("local", num_cpus=2)
    yield ray
    ray.shutdown()


def board(out, ray=False, policies=POLICIES, **kwargs):
    return lb.leaderboard(policies, SCENARIOS, SEEDS, out, workers=2, overrides=SHORT, progress=False, reuse=None,
                          ray=ray, **kwargs)  # fmt: skip


def store_lines(out) -> list[dict]:
    """The store's records in file order, without ``wall_s`` (a measurement: no two runs share it)."""
    lines = (out / lb.RESULTS).read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in lines]


@pytest.mark.ray
@needs_ray
def test_ray_gives_the_process_pool_s_store_and_board(tmp_path, ray_local):
    pool, ray = tmp_path / "pool", tmp_path / "ray"
    b_pool, b_ray = board(pool), board(ray, ray=None)
    assert b_ray["evaluated"] == b_pool["evaluated"] == 3 * len(SCENARIOS) * len(SEEDS)
    for name in OUTPUTS:  # the board, byte for byte (the chart too)
        assert (ray / name).read_bytes() == (pool / name).read_bytes(), name
    assert store_lines(ray) == store_lines(pool)  # the store, line for line, all but the measured wall times
    assert board(ray, ray=None)["evaluated"] == 0  # a re-run on Ray resumes from the store: nothing is missing


def kill_policy(folder, always: bool) -> str:
    """A module of its own per test: a Ray job's workers keep what they imported."""
    name = "killer_always" if always else "killer_once"
    (folder / f"{name}.py").write_text(KILLER.format(always=always))
    return f"{name}:make"


def kills(folder) -> int:
    return len(list(folder.glob("killed-*")))


@pytest.mark.ray
@needs_ray
def test_a_killed_worker_s_episode_is_retried_not_lost(tmp_path, monkeypatch, ray_local):
    monkeypatch.chdir(tmp_path)  # the policy module lives in the working folder, as --policy mypol:make
    spec = kill_policy(tmp_path, always=False)
    got = board(tmp_path / "out", ray=None, policies=[spec])
    assert kills(tmp_path) == 1  # a worker did die, in the middle of the run
    assert got["evaluated"] == 2 * len(SCENARIOS) * len(SEEDS) and got["failures"] == []  # it and the reference
    records = {(r["policy"], r["scenario"], r["seed"]): r for r in store_lines(tmp_path / "out")}
    assert len(records) == got["evaluated"]
    for s in SCENARIOS:
        for seed in SEEDS:  # the killer's episodes are the zero policy's, each once
            zero = evaluate_episode("zero", s, seed, **SHORT)
            assert {k: records[(spec, s, seed)][k] for k in METRICS} == {k: zero[k] for k in METRICS}


@pytest.mark.ray
@needs_ray
def test_a_task_whose_worker_always_dies_is_recorded_as_failed(tmp_path, monkeypatch, ray_local):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(distributed, "MAX_RETRIES", 1)
    spec = kill_policy(tmp_path, always=True)
    got = board(tmp_path / "out", ray=None, policies=[spec])
    failed = [f for f in got["failures"] if f["policy"] == spec]
    assert len(failed) == len(SCENARIOS) * len(SEEDS)  # every episode of it is on the board, scored 1 rad
    assert all("Ray worker died 2 times" in f["error"] for f in failed), failed[0]
    assert kills(tmp_path) == 2 * len(SCENARIOS) * len(SEEDS)  # a try and a retry per task (one seed each)


@pytest.mark.ray
@needs_ray
def test_tune_on_ray_finds_the_local_run_s_trials(tmp_path, ray_local):
    """``robosync tune --ray``: each trial's scenarios run as Ray tasks; the study (every trial's
    parameters and objective) and gains.json's numbers are the local run's."""
    pytest.importorskip("optuna")
    argv = ["tune", "--scenarios", "nominal,disturbance", "--seeds", "10000,10001", "--transients", "2",
            "--duration", "1.5", "--confirm", "1", "--trials", "4"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray"), "--ray"]) == 0
    keep = ("gains", "params", "search_objective", "objective_value", "score", "J_rel", "peak_speed", "trial")
    local, on_ray = (json.loads((tmp_path / d / "gains.json").read_text()) for d in ("local", "ray"))
    assert {k: on_ray[k] for k in keep} == {k: local[k] for k in keep}


def test_without_ray_the_error_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    code = main(["leaderboard", "--policies", "zero", "--scenarios", "nominal", "--seeds", "0", "--duration", "1.5",
                 "--no-reuse", "--ray", "--out", str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "install the [ray] extra" in err and "pip install -e '.[ray]'" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--mode", "torque"], "--backend rllib trains --mode gains --algo ppo or recurrent-ppo; got --mode torque"),
        (["--num-env-runners", "-1"], "--num-env-runners must be >= 0 and --envs-per-runner >= 1, got -1 and 8"),
    ],
)
def test_train_rllib_mistakes_are_one_line_before_any_work(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--backend", "rllib", "--total-timesteps", "10", *argv]) == 2
    assert message in capsys.readouterr().err and list(tmp_path.iterdir()) == []


def test_train_rllib_without_ray_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["train", "--backend", "rllib", "--total-timesteps", "10"]) == 2
    assert "install the [ray] extra" in capsys.readouterr().err and list(tmp_path.iterdir()) == []
