"""The docs stand on their own and say what the code does: no file points outside the project, and
the tables in ``docs/`` are the code's (presets, robot parameters, infos, observation sizes)."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
from decimal import Decimal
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
        if path.name == "LICENSE":
            continue  # a licence text is kept word for word (the BSD disclaimer's capitals match the pattern)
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


def anchors(page: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces as hyphens."""
    headings = re.findall(r"^#+ (.+)$", re.sub(r"```.*?```", "", page.read_text(), flags=re.S), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


def test_docs_links_resolve():
    for page in [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "CONTRIBUTING.md", *DOCS.glob("*.md")]:
        for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)\s]+))?", page.read_text()):  # without a title
            if "://" in target or not (target or anchor):
                continue
            path = page.parent / target if target else page
            assert path.exists(), f"{page.name} links to {target}, which does not exist"
            if anchor and path.suffix == ".md":
                assert anchor in anchors(path), f"{page.name} links to {target}#{anchor}: no such heading"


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


# --- numbers quoted from the committed boards ---------------------------------------------------------------
# A Markdown table quoted from a board has a line `<!-- board: v0 -->` (or v1) right above it; a number in a
# sentence is a link to the board's leaderboard.md whose title names the value: "policy/score", "policy/lo",
# "policy/hi", "policy/worst", "policy/iqm", "policy/SCENARIO" (its J_rel) or "policy/SCENARIO/METRIC".
BOARDS = {"v0": ROOT / "baselines/results/leaderboard", "v1": ROOT / "baselines/results/leaderboard-v1",
          "v2": ROOT / "baselines/results/leaderboard-v2"}
QUOTING = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
TABLE_MARK = re.compile(r"^<!-- board: (v\d+) -->$")
NUMBER = r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?"
BOARD_LINK = re.compile(rf"\[({NUMBER})\]\(([^)\s]*leaderboard[^)\s]*\.md)(?: \"([^\"]*)\")?\)")


def entries(board: str) -> dict[str, dict]:
    """The committed board's rows, by policy, as its leaderboard.json holds them."""
    doc = json.loads((BOARDS[board] / "leaderboard.json").read_text())
    return {e["policy"]: e for e in doc["entries"]}


def agrees(quoted: str, value: float) -> bool:
    """``quoted`` is ``value`` rounded to the significant digits it is written with (two at least)."""
    digits = len(Decimal(quoted).as_tuple().digits)
    return digits >= 2 and float(quoted) == float(f"{value:.{digits}g}")


def cell_values(header: str, cell: str, row: dict) -> list[tuple[str, float]]:
    """(quoted, committed) pairs of one table cell under ``header``; an unknown header is an error."""
    interval = re.fullmatch(rf"({NUMBER}) \[({NUMBER}), ({NUMBER})\]", cell)
    if header == "score [95 % CI]" or header == "IQM [95 % CI]":
        key = "score" if header.startswith("score") else "iqm"
        assert interval, f"{header}: {cell!r} is not 'x [lo, hi]'"
        return list(zip(interval.groups(), [row[key], *row[f"{key}_ci"]]))
    if m := re.fullmatch(r"P\(< (\S+)\) \[95 % CI\]", header):
        assert interval, f"{header}: {cell!r} is not 'x [lo, hi]'"
        other = m.group(1)
        return list(zip(interval.groups(), [row["p_improvement"][other], *row["p_improvement_ci"][other]]))
    if header == "worst":
        worst = re.fullmatch(rf"({NUMBER}) \((\S+)\)", cell)
        assert worst and worst.group(2) == row["worst_scenario"], f"worst: {cell!r}, board {row['worst_scenario']}"
        return [(worst.group(1), row["worst_ratio"])]
    assert header in row["scenarios"], f"a board table has no column {header!r}"
    scenario = row["scenarios"][header]
    v2 = re.fullmatch(rf"({NUMBER})(?: \(({NUMBER})\))?( ▲)?(?: ✗(\d+))?", cell)  # scoring version 2's cell
    assert v2, f"{header}: {cell!r} is not a board cell"
    assert bool(v2.group(3)) == scenario["worse"], f"{header}: {cell!r} and the board's ▲ disagree"
    assert int(v2.group(4) or 0) == scenario.get("diverged_episodes", 0), f"{header}: {cell!r}: diverged episodes"
    pairs = [(v2.group(1), scenario["J_rel"])]
    if v2.group(2) is not None:
        pairs.append((v2.group(2), scenario["J_rel_without_worst"]))
    return pairs


def quoted_tables(text: str) -> list[tuple[int, str, list[str], list[list[str]]]]:
    """(line, board, header, rows) of every table marked as quoted from a board."""
    lines, tables = text.splitlines(), []
    for i, line in enumerate(lines):
        if m := TABLE_MARK.match(line):
            assert lines[i + 1].startswith("| policy |"), f"line {i + 1}: a board mark must sit right above a table"
            header = [c.strip() for c in lines[i + 1].strip("|").split("|")]
            rows = []
            for body in lines[i + 3 :]:
                if not body.startswith("|"):
                    break
                rows.append([c.strip() for c in body.strip("|").split("|")])
            tables.append((i + 1, m.group(1), header, rows))
    return tables


def policy_name(cell: str) -> str:
    return cell.removesuffix(" †").removesuffix(" ‡").strip("`")


def linked_value(board: str, key: str) -> float:
    """The committed value a link title names (module comment above)."""
    policy, field, *metric = key.split("/")
    row = entries(board)[policy]
    named = {"score": row["score"], "lo": row["score_ci"][0], "hi": row["score_ci"][1],
             "worst": row["worst_ratio"], "iqm": row["iqm"]}  # fmt: skip
    if field in named and not metric:
        return named[field]
    return row["scenarios"][field][metric[0] if metric else "J_rel"]


def board_of(page: Path, target: str) -> str:
    folder = (page.parent / target).resolve().parent
    board = next((b for b, f in BOARDS.items() if f.resolve() == folder), None)
    assert board, f"{page.name}: {target} is not a committed board"
    return board


def quoted_numbers(page: Path) -> list[tuple[str, str, float]]:
    """(where, quoted, committed) for every number ``page`` quotes from a board, in tables and in links."""
    text, found = page.read_text(), []
    for line, board, header, rows in quoted_tables(text):
        assert rows, f"{page.name}:{line}: an empty board table"
        for row in rows:
            committed = entries(board)[policy_name(row[0])]
            for head, cell in zip(header[1:], row[1:], strict=True):
                for quoted, value in cell_values(head, cell, committed):
                    found.append((f"{page.name}:{line} {board} {row[0]} {head}", quoted, value))
    for m in BOARD_LINK.finditer(text):
        quoted, target, key = m.groups()
        assert key, f'{page.name}: [{quoted}]({target}) names no value (a title such as "adaptive/score")'
        found.append((f"{page.name} {target} {key}", quoted, linked_value(board_of(page, target), key)))
    return found


def test_every_number_quoted_from_a_board_is_the_committed_one():
    quoted = {page.relative_to(ROOT).as_posix(): quoted_numbers(page) for page in QUOTING}
    wrong = [f"{where}: {q} (board: {v:.6g})" for found in quoted.values() for where, q, v in found if not agrees(q, v)]
    assert not wrong, "quoted board numbers differ from the committed leaderboard.json:\n" + "\n".join(wrong)
    both = {b for where, _, _ in quoted["README.md"] for b in BOARDS if f" {b} " in where}
    assert both == set(BOARDS) and len(quoted["README.md"]) > 200  # both boards' tables are checked


def board_values() -> list[float]:
    """Every number a board's tables show (scores, intervals, worst ratios, IQMs, J_rel and their intervals) but
    the reference's 1, which it is by construction."""
    values = []
    for board in BOARDS:
        for row in entries(board).values():
            values += [row["score"], *row["score_ci"], row["worst_ratio"], row["iqm"], *row["iqm_ci"]]
            for s in row["scenarios"].values():
                values += [s["J_rel"], *s["J_rel_ci"]]
    return [v for v in values if v != 1.0]


def unmarked_numbers(text: str) -> list[str]:
    """The numbers of ``text`` outside code, board tables and board links, written with 3 significant digits
    or more."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = BOARD_LINK.sub("", text)
    for _, _, _, rows in quoted_tables(text):
        for row in rows:
            text = text.replace("| " + " | ".join(row) + " |", "")
    text = re.sub(r"^(?!\| policy \|)\|.*\n(?:\|.*\n)*", "", text, flags=re.M)  # tables of other things than policies
    tokens = re.findall(rf"(?<![\w.\-\[/#])({NUMBER})(?![\w.])", re.sub(r"`[^`]*`", "", text))
    return [t for t in tokens if len(Decimal(t).as_tuple().digits) >= 3]


def test_the_readme_quotes_board_numbers_only_where_the_test_above_checks_them():
    """A board number written in the README's prose without its link would escape the check above."""
    values = board_values()
    loose = [t for t in unmarked_numbers((ROOT / "README.md").read_text()) if any(agrees(t, v) for v in values)]
    assert not loose, f"README numbers that are board numbers but not linked to the board: {loose}"


def test_the_number_check_fails_on_an_edited_number(tmp_path):
    page = tmp_path / "page.md"
    target = BOARDS["v1"] / "leaderboard.md"
    for text, ok in [(f'[0.232]({target} "adaptive/delayed")', True), (f'[0.233]({target} "adaptive/delayed")', False),
                     (f'[0.23]({target} "adaptive/delayed")', True), (f'[0.0121]({target} "adaptive/score")', True),
                     (f'[0.0124]({target} "adaptive/score")', False)]:  # fmt: skip
        page.write_text(text)
        assert [agrees(q, v) for _, q, v in quoted_numbers(page)] == [ok], text
    readme = (ROOT / "README.md").read_text().splitlines()
    start = readme.index("<!-- board: v1 -->")
    table = readme[start : start + 3 + len(entries("v1"))]
    row = next(i for i, line in enumerate(table) if line.startswith("| adaptive | 0.0121"))
    table[row] = table[row].replace("0.232", "0.233")
    page.write_text("\n".join(table))
    assert [q for _, q, v in quoted_numbers(page) if not agrees(q, v)] == ["0.233"]


def test_the_readme_is_a_front_door():
    """At most 250 lines, and what moved out of it is linked from it."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    for page in ("CHANGELOG.md", "CONTRIBUTING.md", "docs/experiments.md", "docs/benchmarks.md", "docs/envs.md"):
        assert f"]({page}" in readme, f"the README does not link {page}"


# --- the commands the pages quote are the CLI's ---------------------------------------------------------------
SHELL_STOP = {"|", "&&", "||", ";", "&", ">", ">>", "2>&1"}
COMMAND = re.compile(r"(?:^|(?<=\s))robosync (?=[a-z])")
PAGES = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted(DOCS.glob("*.md"))]


def quoted_commands(page: Path) -> tuple[list[list[str]], list[list[str]]]:
    """``robosync ...`` lines of a page's code blocks as argv (continuations joined, the block's own
    ``NAME=value`` variables expanded and others left out, cut at a shell operator or comment), and the
    elided (``robosync train ... --flag``) and inline ones as words."""
    text = page.read_text().replace("python -m baselines.cli ", "robosync ")
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
    lines, elided = [], []
    for block in blocks:
        block = block.replace("\\\n", "")
        names = {k: v.strip('"') for k, v in re.findall(r"^(\w+)=(\"[^\"]*\"|\S+)", block, flags=re.M)}
        for line in block.splitlines():
            line = re.sub(r"\$(\w+)", lambda m, names=names: names.get(m.group(1), m.group(0)), line)
            for tail in COMMAND.split(line)[1:]:
                words = shlex.split(tail, comments=True)
                cut = next((i for i, w in enumerate(words) if w in SHELL_STOP), len(words))
                argv = [w for w in words[:cut] if not w.startswith("$")]  # $W: a list the prose gives
                (elided if "..." in argv else lines).append(argv)
    inline = [COMMAND.split(span.replace("\n", " "), maxsplit=1)[1].split()
              for span in re.findall(r"`([^`]+)`", re.sub(r"```.*?```", "", text, flags=re.S)) if COMMAND.search(span)]  # fmt: skip
    return lines, elided + inline


def test_every_quoted_command_parses_and_every_quoted_flag_exists(capsys):
    """A page's command blocks parse with the real parser (no unknown flag, no bad value), and every
    ``--flag`` of an inline ``robosync COMMAND ...`` is one of that command's."""
    from baselines.cli import COMMANDS, build_parser

    def sub(command):
        return build_parser(command)._subparsers._group_actions[0].choices[command]

    checked = 0
    for page in PAGES:
        lines, inline = quoted_commands(page)
        for argv in lines:
            if argv and argv[0] in COMMANDS:
                try:
                    _, extra = build_parser(argv[0]).parse_known_args(argv)
                except SystemExit:
                    pytest.fail(f"{page.name}: robosync {' '.join(argv)}: {capsys.readouterr().err.strip()}")
                assert not extra, f"{page.name}: robosync {' '.join(argv)}: unknown {extra}"
                checked += 1
        for words in inline:
            if words and words[0] in COMMANDS:
                known = {o for action in sub(words[0])._actions for o in action.option_strings}
                flags = {w.strip("[]()").split("=")[0] for w in words[1:] if w.lstrip("[(").startswith("--")}
                assert flags <= known, f"{page.name}: robosync {' '.join(words)}: unknown {flags - known}"
                checked += 1
    assert checked > 100, checked  # the pages quote this many (a parse that found none would pass silently)
