"""The README shows what the committed results say."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def table_rows(text: str, header: str) -> list[str]:
    lines = text.splitlines()
    start = lines.index(header)
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def test_readme_leaderboard_is_the_committed_one():
    board = (ROOT / "baselines/results/leaderboard/leaderboard.md").read_text()
    header = next(line for line in board.splitlines() if line.startswith("| policy | score |"))
    readme = (ROOT / "README.md").read_text()
    assert table_rows(readme, header) == table_rows(board, header)
