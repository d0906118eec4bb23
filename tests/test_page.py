"""The leaderboard page in a real browser: headless Chromium loads it, the table sorts, it fetches nothing."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from baselines.protocol import report
from baselines.protocol.episodes import METRICS
from baselines.protocol.scoring import summarize

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "baselines/results/leaderboard/leaderboard.html"
CHROMIUM = next((p for p in (shutil.which("chromium"), "/usr/bin/chromium") if p and Path(p).exists()), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium to render the page (Debian: apt-get install chromium; .ci/run does it as root)",
)
J = {  # per policy and scenario, J over seeds 0-2
    "reference": {"a": (0.1, 0.2, 0.3), "b": (0.01, 0.02, 0.03)},
    "fast": {"a": (0.05, 0.1, 0.2), "b": (0.02, 0.05, 0.04)},
    "peeker": {"a": (0.01, 0.01, 0.02), "b": (0.001, 0.002, 0.001)},
    "broken": {"a": (1.0, 1.0, 1.0), "b": (0.5, 1.0, 1.0)},
}


def board() -> dict:
    records = {}
    for p, per in J.items():
        for s, values in per.items():
            for seed, value in enumerate(values):
                failed = p == "broken" and value == 1.0
                records[(p, s, seed)] = {**dict.fromkeys(METRICS, 0.1), "J": value, "diverged": failed,
                                         "error": "RuntimeError: no gains" if failed else None,
                                         "policy": p, "scenario": s, "seed": seed}  # fmt: skip
    markers = {"peeker": {"privileged": True}, "fast": {"scenario_aware": True}}
    return summarize(records, list(J), ["a", "b"], (0, 1, 2), markers)


class Rows(HTMLParser):
    """The ``data-policy`` of each row of ``#board``, in document order, and the failures' rows."""

    def __init__(self):
        super().__init__()
        self.table, self.policies, self.failure_rows = None, [], 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self.table = attrs.get("id")
        elif tag == "tr" and self.table == "board" and "data-policy" in attrs:
            self.policies.append(attrs["data-policy"])
        elif tag == "tr" and self.table == "failures":
            self.failure_rows += 1  # the header row included


def chromium(*args: str, tmp_path: Path) -> str:
    profile = tmp_path / "profile"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", *args]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def rows(page: Path, query: str, tmp_path: Path) -> Rows:
    parsed = Rows()
    parsed.feed(chromium("--dump-dom", page.as_uri() + query, tmp_path=tmp_path))
    return parsed


@pytest.fixture
def page(tmp_path) -> Path:
    b = board()
    report.write_outputs(b, tmp_path)
    return tmp_path / "leaderboard.html"


def test_the_page_is_self_contained(page):
    text = page.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)|@import|url\(""", text)
    assert 'src="data:image/png;base64,' in text and "<script>" in text and "<style>" in text
    assert "peeker †" in text and "fast ‡" in text and "RuntimeError: no gains" in text


@pytest.mark.slow
@needs_chromium
def test_chromium_renders_a_row_per_policy_and_sorting_reorders_them(page, tmp_path):
    by_score, unsorted = [e["policy"] for e in board()["entries"]], rows(page, "", tmp_path)
    assert unsorted.policies == by_score == ["peeker", "reference", "fast", "broken"]
    a_ratio = {e["policy"]: e["scenarios"]["a"]["J_rel"] for e in board()["entries"]}
    by_a = sorted(a_ratio, key=a_ratio.get)
    assert by_a != by_score  # sorting by a must move rows
    assert rows(page, "?sort=a", tmp_path).policies == by_a
    assert rows(page, "?sort=a&order=descending", tmp_path).policies == by_a[::-1]
    assert rows(page, "?sort=policy", tmp_path).policies == sorted(by_score)
    assert unsorted.failure_rows == 1 + 5  # the five episodes of "broken" with J = 1


@needs_chromium
def test_the_committed_page_renders_and_a_screenshot_is_saved(tmp_path):
    parsed = rows(COMMITTED, "?sort=ring16", tmp_path)
    assert len(parsed.policies) == len(set(parsed.policies)) >= 5
    shot = tmp_path / "leaderboard.png"
    chromium(f"--screenshot={shot}", "--window-size=1400,1100", "--hide-scrollbars", COMMITTED.as_uri(),
             tmp_path=tmp_path)  # fmt: skip
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


@needs_chromium
def test_chromium_renders_the_rows_robustness_profiles_beside_the_board(tmp_path):
    """The committed v0 board with the committed robustness profiles (``robosync leaderboard --robustness``;
    the default on boards not frozen): a profile row per board row that has one, a small curve per axis,
    the curves' image, and the board above still sorts."""
    from baselines import leaderboard as lb
    from tests.test_board_power import committed_board

    b = committed_board()
    report.write_outputs(b, tmp_path, lb.robustness_sections(lb.ROBUSTNESS, [e["policy"] for e in b["entries"]]))
    page = tmp_path / "leaderboard.html"
    dom = chromium("--dump-dom", page.as_uri() + "?sort=ring16", tmp_path=tmp_path)
    parsed = Rows()
    parsed.feed(dom)
    ring16 = sorted(b["entries"], key=lambda e: e["scenarios"]["ring16"]["J_rel"])
    assert parsed.policies == [e["policy"] for e in ring16]
    profiles = json.loads(lb.ROBUSTNESS.read_text())
    robustness = dom.split('<table id="robustness">')[1].split("</table>")[0]
    rows = re.findall(r'<tr data-policy="([^"]+)"', robustness)
    assert rows == [e["policy"] for e in profiles["entries"] if e["policy"] in parsed.policies] and len(rows) >= 7
    shown = [e for e in profiles["entries"] if e["policy"] in rows]
    runs = sum(e["axes"][a["name"]]["score"] is not None for e in shown for a in profiles["axes"])
    assert robustness.count('<svg class="curve"') == runs and robustness.count('<td class="na"') == len(shown) * len(
        profiles["axes"]
    ) - runs  # a curve where a policy runs the axis, n/a where it cannot (the reasons listed below the table)
    assert all(reason in dom for e in shown for a in e["axes"].values() if (reason := a.get("not_applicable")))
    assert re.search(r'<img id="robustness-curves"[^>]* src="data:image/png;base64,[A-Za-z0-9+/]{1000}', dom)
    missing = [p for p in parsed.policies if p not in rows]
    assert ("No profile yet: " + ", ".join(missing)) in dom if missing else "robustness-missing" not in dom
