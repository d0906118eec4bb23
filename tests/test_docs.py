"""The docs stand on their own and say what the code does: no file points outside the project, and
the tables in ``docs/`` are the code's (presets, robot parameters, infos, observation sizes)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from envs import robosync_v0
from envs.robosync.dynamics import ArmParams
from envs.robosync.scenario import NOMINAL_MODEL, PAPER_ROBOTS, PRESETS, Scenario, coupling_graph

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

# Built from pieces, so that this file does not match itself.
OUTSIDE = [
    re.compile(r"(?<![A-Za-z])" + "SP" + r"EC(?![a-z])"),  # the product brief, which users never get
    re.compile("sha" + "red/"),  # the folder beside the repository
    re.compile(r"\b\d{3}_[0-9a-f]{16}\b"),  # the paper's file name there
]


def project_files() -> list[Path]:
    """Every file a user gets: tracked or not yet committed, not ignored."""
    names = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.splitlines()  # fmt: skip
    return [ROOT / n for n in names if (ROOT / n).is_file()]


def test_no_file_points_outside_the_project():
    hits = []
    for path in project_files():
        data = path.read_bytes()
        if b"\0" in data[:4096]:
            continue  # binary (figures, models)
        for lineno, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
            if any(p.search(line) for p in OUTSIDE):
                hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:100]}")
    assert not hits, "cite the paper by its title and the project's own docs instead:\n" + "\n".join(hits)


def table(path: Path, header_start: str) -> list[list[str]]:
    """The body rows of the Markdown table whose header row starts with ``header_start``."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip().strip("`") for c in line.strip("|").split("|")])
    return rows


def test_preset_table_is_the_presets():
    rows = table(DOCS / "scenarios.md", "| preset | robots | coupling |")
    assert [r[0] for r in rows] == list(PRESETS)
    for name, robots, coupling, _, t_on, duration, limit, _ in rows:
        s = Scenario.preset(name)
        assert int(robots.split(",")[0]) == s.n_robots, name
        gain, graph = coupling_graph(s.coupling_array)
        assert coupling == f"{graph}, K = {gain:g}", name
        assert (float(t_on), float(duration), float(limit)) == (s.t_on, s.duration, s.torque_limit), name
        assert ("spread" in robots) == (s.spread is not None), name
        assert ("paper robots" in robots) == (s.robots == PAPER_ROBOTS), name


def _pair(text: str) -> tuple[float, float]:
    return tuple(float(v) for v in text.strip("()").split(","))


def test_paper_robot_table_is_the_paper_robots():
    rows = table(DOCS / "robots.md", "| robot | m1 | m2 |")
    assert len(rows) == len(PAPER_ROBOTS)
    for (i, m1, m2, *pairs), robot in zip(rows, PAPER_ROBOTS):
        expected = ArmParams(
            m1=float(m1), m2=float(m2), **dict(zip(("Bv", "Bf1", "w1", "Bf2", "w2"), map(_pair, pairs)))
        )
        assert robot == expected, f"robot {i}"


def test_geometry_table_is_the_arm_defaults():
    rows = table(DOCS / "robots.md", "| parameter | value | unit |")
    defaults = ArmParams()
    assert {name: float(v) for name, v, _ in rows} == {
        n: getattr(defaults, n) for n in ("l1", "l2", "lc1", "lc2", "I1", "I2", "g")
    }
    text = (DOCS / "robots.md").read_text()
    assert (
        f"`m1 = {NOMINAL_MODEL.m1}`,\n`m2 = {NOMINAL_MODEL.m2}` kg (`m1` differs from the default arm's {defaults.m1} kg"
        in text
    )
    assert f"`m1 = {defaults.m1}`, `m2 = {defaults.m2}` kg" in text


def test_infos_table_is_what_the_envs_report():
    keys = [r[0] for r in table(DOCS / "envs.md", "| key | meaning | unit |")]
    env = robosync_v0.parallel_env("nominal", duration=0.01)
    _, infos = env.reset(seed=0)
    assert sorted(keys) == sorted(infos["robot_0"])


@pytest.mark.parametrize("n", [1, 3, 8])
def test_documented_observation_size_holds(n):
    rows = table(DOCS / "envs.md", "| index | observation | unit |")
    assert [r[0] for r in rows[:4]] == ["0-1", "2-3", "4-5", "6-7"]
    env = robosync_v0.parallel_env("nominal", n_robots=n, duration=0.01)
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"].shape == (2 * n + 6,)  # "(2 l + 6,)"
    y_d = obs["robot_0"][2:4]
    np.testing.assert_array_equal(obs[f"robot_{n - 1}"][2:4], y_d)  # every agent sees the same y_d at 2-3


def test_docs_links_resolve():
    for page in [ROOT / "README.md", *DOCS.glob("*.md")]:
        for target in re.findall(r"\]\(([^)#]+)\)", page.read_text()):
            if "://" not in target:
                assert (page.parent / target).exists(), f"{page.name} links to {target}, which does not exist"


def test_quick_start_lines_share_one_venv_and_install_the_cpu_torch_first():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [line for line in block.splitlines() if line and not line.startswith("#")]
    assert sum("-m venv" in c for c in commands) == 1 and "-m venv" in commands[0]  # made once, first
    for extra in ("'.[test]'", "'.[rl]'"):
        line = next(c for c in commands if extra in c)
        assert line.index("torch==") < line.index(extra), line
    assert "robosync reference" in block and "docs/paper.gif" in readme
    assert (ROOT / "docs" / "paper.gif").stat().st_size < 3_000_000
