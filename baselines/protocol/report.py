"""The leaderboard's outputs: Markdown, CSV, JSON, a PNG chart and a self-contained HTML page.

Every output is a pure function of the board (``baselines.protocol.scoring.summarize``), written
atomically by :func:`write_outputs`, so the same records give the same files, byte for byte.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path

from baselines.protocol.episodes import METRICS, seed_sets
from baselines.protocol.outputs import write_atomic
from baselines.protocol.scoring import IMPROVEMENT_OVER, REFERENCE

OUTPUTS = ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.png", "leaderboard.html")
WORSE = "▲"
"""marks a scenario where a policy is worse than the reference (J_rel > 1)"""
DIVERGED = "✗"
"""(scoring version 2) before the number of the column's diverged or failed episodes, which its IQM may trim"""
_COLUMN_LEGEND = {
    1: "J_rel = mean J over the seeds / the reference's mean J",
    2: "J_rel = the IQM (mean of the middle half) of the per-seed J / J_reference of the same seed and, in "
    "brackets, the same without the column's worst seed (the seed of its largest ratio)",
}
"""what a scenario's cell is, per scoring version"""
LEGEND = (
    "**score** = geometric mean over the scenarios of J / J_reference: the paper's controller is 1.00, lower is "
    "better; [lo, hi] its 95 % bootstrap interval (seeds resampled within each scenario). J = min(e_track + "
    "e_sync, 1) [rad] over [t_on + 1 s, duration] (1 rad for a diverged or failed episode); per scenario the "
    f"table shows {{column}}, {WORSE} where it is above 1 (worse than "
    "the reference); **worst** is the largest J_rel. † privileged: reads the true state and parameters. "
    "‡ scenario-aware: configured per scenario. Beside the score: **IQM**, the mean of the middle half of the "
    "per-episode J / J_reference (same scenario and seed), and **P(< other)**, the probability that an episode "
    "costs less than the other policy's on the same scenario and seed (ties count 1/2), each with its 95 % "
    "interval from the same resamples."
)


def legend(board: dict) -> str:
    """The board's legend: :data:`LEGEND` with its scoring version's column statistic."""
    text = LEGEND.replace("{column}", _COLUMN_LEGEND[board["scoring_version"]])
    if board["scoring_version"] > 1:
        text += f" {DIVERGED}n after a cell: n of its episodes diverged or failed (its IQM may trim up to a quarter)."
    return text


def num(x: float | None, digits: int = 3) -> str:
    """``digits`` significant digits; ``-`` for None."""
    if x is None:
        return "-"
    if not math.isfinite(x):
        return str(x)
    s = f"{x:#.{digits}g}"
    return s.rstrip(".") if "e" not in s else f"{x:.{digits - 1}e}"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.3g}%"


def _ci(ci) -> str:
    return f"[{num(ci[0])}, {num(ci[1])}]"


def name(e: dict) -> str:
    """The policy with its markers: † privileged, ‡ scenario-aware."""
    return e["policy"] + (" †" if e["privileged"] else "") + (" ‡" if e.get("scenario_aware") else "")


def _cell(m: dict) -> str:
    """A scenario's J_rel, marked where worse than the reference; (scoring version 2) in brackets without
    its worst seed."""
    without = f" ({num(m['J_rel_without_worst'])})" if m.get("J_rel_without_worst") is not None else ""
    diverged = f" {DIVERGED}{m['diverged_episodes']}" if m.get("diverged_episodes") else ""
    return num(m["J_rel"]) + without + (f" {WORSE}" if m["worse"] else "") + diverged


def seeds_text(seeds, suite=None) -> str:
    """``seeds`` as a range or list, with the name of ``suite``'s split they are (``episodes.seed_sets``)."""
    named = next((k for k, v in seed_sets(suite).items() if tuple(seeds) == v), None)
    seeds = list(seeds)
    span = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ", ".join(map(str, seeds))
    return f"{span} ({named})" if named else span


def _scenarios(board: dict) -> list[str]:
    return list(board["entries"][0]["scenarios"])


def _summary_line(board: dict) -> str:
    scenarios, seeds = _scenarios(board), board["seeds"]
    return (f"Suite {board['suite']} (version {board['suite_version']}, env v{board['env_version']}, scoring "
            f"version {board['scoring_version']}), seeds {seeds_text(seeds, board['suite'])}: {_count(len(scenarios), 'scenario')}, "
            f"{_count(len(seeds) * len(scenarios), 'episode')} per policy"
            + (f"; overrides {board['overrides']}" if board["overrides"] else "") + ".")  # fmt: skip


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _separation_text(board: dict) -> str:
    pairs = board["not_separated"]
    if len(board["entries"]) < 2:
        return "One policy only: there is no pair to separate."
    if not pairs:
        return "Every pair of policies is separated: no two 95 % score intervals overlap."
    return "Not separated (95 % score intervals overlap): " + "; ".join(f"{a} and {b}" for a, b in pairs) + "."


def score_table(board: dict) -> list[str]:
    """The Markdown table of scores (the one the README shows)."""
    scenarios = _scenarios(board)
    lines = ["| policy | score [95 % CI] | worst | " + " | ".join(scenarios) + " |",
             "|---|---|---:|" + "---:|" * len(scenarios)]  # fmt: skip
    for e in board["entries"]:
        cells = [_cell(e["scenarios"][s]) for s in scenarios]
        worst = f"{num(e['worst_ratio'])} ({e['worst_scenario']})"
        lines.append(f"| {name(e)} | {num(e['score'])} {_ci(e['score_ci'])} | {worst} | " + " | ".join(cells) + " |")
    return lines


def _p(e: dict, other: str) -> str:
    """``P(< other)`` with its interval; ``-`` where ``other`` is not on the board."""
    if other not in e["p_improvement"]:
        return "-"
    return f"{num(e['p_improvement'][other])} {_ci(e['p_improvement_ci'][other])}"


def statistics_table(board: dict) -> list[str]:
    """The Markdown table of the statistics beside the score: IQM and P(improvement), with intervals."""
    lines = ["| policy | IQM [95 % CI] | " + " | ".join(f"P(< {o}) [95 % CI]" for o in IMPROVEMENT_OVER) + " |",
             "|---|---|" + "---|" * len(IMPROVEMENT_OVER)]  # fmt: skip
    for e in board["entries"]:
        cells = [f"{num(e['iqm'])} {_ci(e['iqm_ci'])}", *(_p(e, o) for o in IMPROVEMENT_OVER)]
        lines.append(f"| {name(e)} | " + " | ".join(cells) + " |")
    return lines


def terminal_summary(board: dict) -> str:
    """What a run prints: the summary line, the table, the separation line."""
    return "\n".join([_summary_line(board), "", *score_table(board), "", _separation_text(board)])


def to_markdown(board: dict) -> str:
    scenarios = _scenarios(board)
    lines = [f"# robosync leaderboard (suite {board['suite']})", "", _summary_line(board), legend(board), "",
             *score_table(board)]  # fmt: skip
    lines += ["", _separation_text(board), "", "## Beside the geometric mean", "", *statistics_table(board)]
    lines += ["", "## Raw metrics (means over the seeds)", "",
              "| policy | scenario | e_track [rad] | e_sync [rad] | e_max [rad] | u_rms [N m] | saturated | diverged | "
              "J [rad] | J_rel [95 % CI] |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for e in board["entries"]:
        for s in scenarios:
            m = e["scenarios"][s]
            lines.append(f"| {name(e)} | {s} | {num(m['e_track'])} | {num(m['e_sync'])} | {num(m['e_max'])} | "
                         f"{num(m['u_rms'])} | {_pct(m['saturated'])} | {_pct(m['diverged'])} | {num(m['J'])} | "
                         f"{_cell(m)} {_ci(m['J_rel_ci'])} |")  # fmt: skip
    if board["failures"]:
        lines += ["", "## Failed episodes (scored as diverged)", "", "| policy | scenario | seed | error |",
                  "|---|---|---:|---|"]  # fmt: skip
        for f in board["failures"]:
            lines.append(f"| {f['policy']} | {f['scenario']} | {f['seed']} | {f['error'].replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def to_csv(board: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    improvement = [f"p_improvement_{o}{end}" for o in IMPROVEMENT_OVER for end in ("", "_lo", "_hi")]
    w.writerow(["policy", "privileged", "scenario_aware", "score", "score_lo", "score_hi", "worst_ratio", "iqm",
                "iqm_lo", "iqm_hi", *improvement, "scenario", *METRICS, "J_rel", "J_rel_lo", "J_rel_hi", "worse"])  # fmt: skip
    for e in board["entries"]:
        p = [x for o in IMPROVEMENT_OVER
             for x in ((e["p_improvement"][o], *e["p_improvement_ci"][o]) if o in e["p_improvement"] else ("",) * 3)]  # fmt: skip
        head = [e["policy"], e["privileged"], e["scenario_aware"], repr(e["score"]), *map(repr, e["score_ci"]),
                repr(e["worst_ratio"]), repr(e["iqm"]), *map(repr, e["iqm_ci"]), *p]  # fmt: skip
        for s, m in e["scenarios"].items():
            w.writerow([*head, s, *(m[k] for k in METRICS), m["J_rel"], *m["J_rel_ci"], m["worse"]])
    return buf.getvalue()


def to_png(board: dict) -> bytes:
    """Grouped bars of J_rel per scenario for every policy but the reference (log scale), with
    their 95 % intervals as error bars."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, Agg by default

    scenarios = _scenarios(board)
    others = [e for e in board["entries"] if e["policy"] != REFERENCE]
    fig = Figure(figsize=(max(6.0, 1.1 * len(scenarios)) + 3.0, 4.0), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(others))
    for k, e in enumerate(others):
        xs = [i - 0.4 + width * (k + 0.5) for i in range(len(scenarios))]
        ms = [e["scenarios"][s] for s in scenarios]
        ys = [m["J_rel"] for m in ms]
        err = [[y - m["J_rel_ci"][0] for y, m in zip(ys, ms)], [m["J_rel_ci"][1] - y for y, m in zip(ys, ms)]]
        ax.bar(xs, ys, width, yerr=err, capsize=2, error_kw={"lw": 0.8},
               label=f"{name(e)} (score {num(e['score'])} {_ci(e['score_ci'])})")  # fmt: skip
    ax.axhline(1.0, color="k", lw=1, ls="--", label="reference = 1")
    ax.set_yscale("log")
    ax.set_xticks(range(len(scenarios)), scenarios, rotation=20)
    ax.set_ylabel("J / J_reference (lower is better)")
    ax.set_title(f"robosync suite {board['suite']}, seeds {seeds_text(board['seeds'], board['suite'])}; bars: 95 % intervals")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    return buf.getvalue()


# --- the page ----------------------------------------------------------------------------------
_STYLE = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1280px;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0}
th,td{border-bottom:1px solid #ddd;padding:.25em .6em;text-align:right;white-space:nowrap}
th:first-child,td:first-child{text-align:left}
th{cursor:pointer;user-select:none;background:#f4f4f4}
th[aria-sort=ascending]::after{content:" \\25B4"}th[aria-sort=descending]::after{content:" \\25BE"}
td.worse{color:#a40000}tr.privileged td:first-child,tr.aware td:first-child{font-style:italic}
td.ci{color:#666;font-size:90%}tr.reference{background:#f7fbff}
.legend{color:#444;max-width:80em}img{max-width:100%}summary{cursor:pointer;font-weight:600;margin:.8em 0}
"""
_SCRIPT = """
function sortBy(th){
  const table=th.closest('table'),body=table.tBodies[0],col=[...th.parentNode.children].indexOf(th);
  const dir=th.getAttribute('aria-sort')==='ascending'?'descending':'ascending';
  table.querySelectorAll('th').forEach(h=>h.removeAttribute('aria-sort'));
  th.setAttribute('aria-sort',dir);
  const key=r=>{const c=r.children[col],v=c.dataset.value;return v===undefined?c.textContent:parseFloat(v)};
  const rows=[...body.rows].sort((a,b)=>{const x=key(a),y=key(b);
    const c=typeof x==='number'?x-y:String(x).localeCompare(String(y));return dir==='ascending'?c:-c});
  rows.forEach(r=>body.appendChild(r));
}
document.querySelectorAll('th').forEach(th=>th.addEventListener('click',()=>sortBy(th)));
const q=new URLSearchParams(location.search),key=q.get('sort');
if(key){const th=document.querySelector('#board th[data-key="'+CSS.escape(key)+'"]');
  if(th){th.click();if(q.get('order')==='descending')th.click();}}
"""


def _td(text: str, value: float | None = None, cls: str = "") -> str:
    attrs = f' data-value="{value!r}"' if value is not None and math.isfinite(value) else ""
    attrs += f' class="{cls}"' if cls else ""
    return f"<td{attrs}>{html.escape(text)}</td>"


def _row_class(e: dict) -> str:
    classes = [c for c, on in (("privileged", e["privileged"]), ("aware", e["scenario_aware"]),
                               ("reference", e["policy"] == REFERENCE)) if on]  # fmt: skip
    return f' class="{" ".join(classes)}"' if classes else ""


def _board_table(board: dict) -> str:
    scenarios = _scenarios(board)
    head = ['<th data-key="policy">policy</th>', '<th data-key="score">score</th>', '<th data-key="ci">95 % CI</th>',
            '<th data-key="worst">worst</th>', '<th data-key="iqm">IQM [95 % CI]</th>',
            *(f'<th data-key="p-{o}">P(&lt; {o}) [95 % CI]</th>' for o in IMPROVEMENT_OVER),
            *(f'<th data-key="{html.escape(s)}">{html.escape(s)}</th>' for s in scenarios)]  # fmt: skip
    rows = []
    for e in board["entries"]:
        cells = [_td(name(e)), _td(num(e["score"]), e["score"]), _td(_ci(e["score_ci"]), e["score_ci"][0], "ci"),
                 _td(f"{num(e['worst_ratio'])} ({e['worst_scenario']})", e["worst_ratio"]),
                 _td(f"{num(e['iqm'])} {_ci(e['iqm_ci'])}", e["iqm"]),
                 *(_td(_p(e, o), e["p_improvement"].get(o)) for o in IMPROVEMENT_OVER)]  # fmt: skip
        for s in scenarios:
            m = e["scenarios"][s]
            cells.append(_td(_cell(m), m["J_rel"], "worse" if m["worse"] else ""))
        rows.append(f'<tr data-policy="{html.escape(e["policy"])}"{_row_class(e)}>' + "".join(cells) + "</tr>")
    return ('<table id="board"><thead><tr>' + "".join(head) + "</tr></thead><tbody>\n" + "\n".join(rows)
            + "\n</tbody></table>")  # fmt: skip


def _raw_table(board: dict) -> str:
    cols = ["policy", "scenario", "e_track [rad]", "e_sync [rad]", "e_max [rad]", "u_rms [N m]", "saturated",
            "diverged", "J [rad]", "J_rel", "J_rel 95 % CI"]  # fmt: skip
    rows = []
    for e in board["entries"]:
        for s, m in e["scenarios"].items():
            cells = [_td(name(e)), _td(s), *(_td(num(m[k]), m[k]) for k in ("e_track", "e_sync", "e_max", "u_rms")),
                     _td(_pct(m["saturated"]), m["saturated"]), _td(_pct(m["diverged"]), m["diverged"]),
                     _td(num(m["J"]), m["J"]), _td(_cell(m), m["J_rel"], "worse" if m["worse"] else ""),
                     _td(_ci(m["J_rel_ci"]), m["J_rel_ci"][0], "ci")]  # fmt: skip
            rows.append("<tr>" + "".join(cells) + "</tr>")
    return ('<table id="raw"><thead><tr>' + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr></thead><tbody>\n"
            + "\n".join(rows) + "\n</tbody></table>")  # fmt: skip


def _failures_html(board: dict) -> str:
    if not board["failures"]:
        return "<p>No failed episodes.</p>"
    rows = "\n".join("<tr>" + _td(f["policy"]) + _td(f["scenario"]) + _td(str(f["seed"]), f["seed"]) + _td(f["error"])
                     + "</tr>" for f in board["failures"])  # fmt: skip
    return (f'<table id="failures"><thead><tr><th>policy</th><th>scenario</th><th>seed</th><th>error</th></tr></thead>'
            f"<tbody>\n{rows}\n</tbody></table>")  # fmt: skip


def _inline(markdown: str) -> str:
    """The legend's ``**bold**`` as <b>, the rest escaped."""
    parts = html.escape(markdown).split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))


def to_html(board: dict, png: bytes, sections: tuple[str, ...] = ()) -> str:
    """A self-contained page: the sortable board (click a header; ``?sort=<column>`` sorts on
    load), the raw metrics on demand, the chart inline, ``sections`` (HTML fragments, e.g. the rows'
    robustness profiles), the failed episodes. Nothing is fetched."""
    title = f"robosync leaderboard (suite {board['suite']})"
    chart = base64.b64encode(png).decode()
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_STYLE}</style></head>
<body><h1>{html.escape(title)}</h1>
<p>{html.escape(_summary_line(board))}</p>
<p class="legend">{_inline(legend(board))} Click a column header to sort.</p>
{_board_table(board)}
<p id="separation">{html.escape(_separation_text(board))}</p>
<details id="raw-metrics"><summary>Raw metrics (means over the seeds)</summary>
{_raw_table(board)}
</details>
<h2>J ratios per scenario</h2>
<img id="chart" alt="J / J_reference per scenario, log scale, with 95 % intervals" src="data:image/png;base64,{chart}">
{"".join(sections)}<h2>Failed episodes</h2>
{_failures_html(board)}
<script>{_SCRIPT}</script>
</body></html>
"""


def write_outputs(board: dict, out: Path, sections: tuple[str, ...] = ()) -> None:
    """Every output of ``board`` into the folder ``out``, each written atomically; ``sections``: HTML
    fragments for the page (:func:`to_html`)."""
    out = Path(out)
    png = to_png(board)
    write_atomic(out / "leaderboard.md", to_markdown(board).encode())
    write_atomic(out / "leaderboard.csv", to_csv(board).encode())
    write_atomic(out / "leaderboard.json", (json.dumps(board, indent=2) + "\n").encode())
    write_atomic(out / "leaderboard.png", png)
    write_atomic(out / "leaderboard.html", to_html(board, png, sections).encode())
