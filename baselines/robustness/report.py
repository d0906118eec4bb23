"""A robustness sweep's outputs: the summary (JSON), a Markdown table, one PNG of the curves, a static page.

Every output is a pure function of the summary (:func:`summarize`), written atomically, so the same
records give the same files.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

from baselines.protocol.outputs import png_bytes, write_atomic
from baselines.protocol.scoring import REFERENCE
from baselines.robustness.axes import NOT_YET
from baselines.robustness.scoring import FAIL_J, HOLD_FACTOR, ROBUSTNESS_SCORING_VERSION, axis_score, overall
from baselines.robustness.sweep import Sweep, mean_J
from envs.robosync.suites import ENV_VERSION

OUTPUTS = ("robustness.json", "robustness.md", "robustness.png", "robustness.html")


def _geomean(xs: list[float]) -> float:
    return math.exp(math.fsum(math.log(x) for x in xs) / len(xs))


def command(spec: str, sweep: Sweep) -> str:
    """The command line that reproduces a policy's row."""
    parts = ["robosync robustness", f"--policy {spec}", f"--suite {sweep.suite.name}",
             f"--scenarios {','.join(sweep.scenarios)}", f"--axes {','.join(a.name for a in sweep.axes)}",
             f"--seeds {','.join(map(str, sweep.seeds))}",
             f"--duration {'full' if sweep.duration is None else f'{sweep.duration:g}'}"]  # fmt: skip
    if sweep.levels is not None:
        parts.append(f"--levels {sweep.levels}")
    return " ".join(parts)


def summarize(sweep: Sweep, records: dict, policies: dict, not_applicable: dict | None = None) -> dict:
    """The summary of a sweep's ``records`` (``run_sweep``'s) for ``policies`` (spec -> Policy, the reference
    among them): per policy and axis the curve (mean J per scenario, its ratio to the reference's nominal J,
    diverged episodes per level), the score and the breaking level, or, for an axis in ``not_applicable``
    (``run_sweep``'s: ``{spec: {axis name: reason}}``), ``score`` None and the reason; the overall score over
    the axes the policy can run, and how many those are (``axes_scored``)."""

    def level(p, axis_name, lv) -> dict:
        per = {s: [records[(p, axis_name, lv, s, seed)] for seed in sweep.seeds] for s in sweep.scenarios}
        J = {s: mean_J(rs) for s, rs in per.items()}
        return {
            "J": J,
            "diverged": sum(bool(r["diverged"]) for rs in per.values() for r in rs),
            "J_rel": _geomean([J[s] / ref[s] for s in sweep.scenarios]),
        }

    ref = {s: mean_J([records[(REFERENCE, None, None, s, seed)] for seed in sweep.seeds]) for s in sweep.scenarios}
    entries = []
    for spec, info in policies.items():
        refused = (not_applicable or {}).get(spec, {})
        if not any((spec, a.name, sweep.levels_of(a)[1], sweep.scenarios[0], sweep.seeds[0]) in records
                   or a.name in refused for a in sweep.axes):  # fmt: skip
            continue  # the reference when it was run at its nominal level only
        nominal = level(spec, None, None)
        axes = {}
        for axis in sweep.axes:
            if axis.name in refused:
                axes[axis.name] = {"score": None, "not_applicable": refused[axis.name]}
                continue
            levels = sweep.levels_of(axis)
            curve = [nominal] + [level(spec, axis.name, v) for v in levels[1:]]
            s = axis_score(curve, ref)
            axes[axis.name] = {"score": s["score"], "breaks_at": s["breaks_at"],
                               "breaks_at_level": None if s["breaks_at"] is None else levels[s["breaks_at"]],
                               "holds": s["holds"], "J_rel": [c["J_rel"] for c in curve],
                               "J": [c["J"] for c in curve], "diverged": [c["diverged"] for c in curve]}  # fmt: skip
        scored = [a["score"] for a in axes.values() if a["score"] is not None]
        entries.append({"policy": spec, "version": info.version, "privileged": info.privileged,
                        "scenario_aware": info.scenario_aware, "nominal_J_rel": nominal["J_rel"],
                        "overall": overall(scored) if scored else None, "axes_scored": len(scored), "axes": axes,
                        "command": command(spec, sweep)})  # fmt: skip
    entries.sort(key=lambda e: (-(e["overall"] if e["overall"] is not None else -1.0), e["nominal_J_rel"], e["policy"]))
    return {"robustness_scoring_version": ROBUSTNESS_SCORING_VERSION, "env_version": ENV_VERSION,
            "hold_factor": HOLD_FACTOR, "fail_J": FAIL_J, **sweep.config(), "reference_nominal_J": ref, "entries": entries,
            "not_yet_axes": NOT_YET}  # fmt: skip


def applies(e: dict, axis_name: str) -> bool:
    """Whether the entry's policy runs the axis (it is not ``not_applicable``)."""
    return e["axes"][axis_name]["score"] is not None


NOT_APPLICABLE = "n/a"
"""what a cell of an axis the policy cannot run shows (the reasons are listed under the table)"""


def _n(x: float) -> str:
    return f"{x:.3g}"


def _name(e: dict) -> str:
    return e["policy"] + (" †" if e["privileged"] else "") + (" ‡" if e["scenario_aware"] else "")


def _overall(summary: dict, e: dict) -> str:
    """The overall score, with how many axes it is over when the policy cannot run them all."""
    if e["overall"] is None:
        return "n/a"
    n = len(summary["axes"])
    return _n(e["overall"]) + ("" if e["axes_scored"] == n else f" ({e['axes_scored']} of {n} axes)")


def breaking_level(summary: dict, e: dict, axis: dict) -> str:
    """The first level of ``axis`` (a summary's axis) that does not hold for the entry ``e``, as the tables show
    it: the level's label, ``nominal``, ``> last`` (every level holds) or ``n/a`` (the policy cannot run it)."""
    a = e["axes"][axis["name"]]
    if a["score"] is None:
        return NOT_APPLICABLE
    if a["breaks_at"] is None:
        return f"> {axis['labels'][-1]}"
    return "nominal" if a["breaks_at"] == 0 else axis["labels"][a["breaks_at"]]


LEGEND = (
    "Per axis: the **score** (the fraction of the levels past the nominal one that hold: no episode diverged "
    "and, on every scenario, the mean J over the seeds within {factor:g}x the policy's own nominal mean J (or "
    "the reference's, if larger) and "
    "below {fail:g} rad, half the cost of failure) "
    "and, after the slash, the first level that does not hold (> the last level: it holds at every level "
    "swept). **n/a**: the policy cannot run the axis (it refuses the scenario; the reasons are listed below the "
    "table), which is not scored. **overall** = the mean of the scores of the axes the policy can run (with "
    "their count where it cannot run every one). **J/J_ref** = the policy's nominal J over the reference's "
    "(geometric mean over the scenarios)."
)


def refusals(summary: dict) -> list[tuple[str, list[str], str]]:
    """``(policy, axes, reason)`` for every axis a policy cannot run, the axes of one reason together."""
    out = []
    for e in summary["entries"]:
        by_reason: dict[str, list[str]] = {}
        for a in summary["axes"]:
            if not applies(e, a["name"]):
                by_reason.setdefault(e["axes"][a["name"]]["not_applicable"], []).append(a["name"])
        out += [(e["policy"], names, reason) for reason, names in by_reason.items()]
    return out


def to_markdown(summary: dict) -> str:
    axes = summary["axes"]
    lines = [f"# robosync robustness (suite {summary['suite']}: {', '.join(summary['scenarios'])})", "",
             _summary_line(summary), "", LEGEND.format(factor=summary["hold_factor"], fail=summary["fail_J"]), "",
             "| policy | overall | J/J_ref | " + " | ".join(f"{a['name']} [{a['unit']}]" for a in axes) + " |",
             "|---|---:|---:|" + "---|" * len(axes)]  # fmt: skip
    for e in summary["entries"]:
        cells = [_score_cell(summary, e, a) for a in axes]
        lines.append(f"| {_name(e)} | {_overall(summary, e)} | {_n(e['nominal_J_rel'])} | " + " | ".join(cells) + " |")
    if refused := refusals(summary):
        lines += ["", "Not applicable (n/a):", ""]
        lines += [f"- {p}, {', '.join(names)}: {reason}" for p, names, reason in refused]
    lines += ["", "## Levels", "", "| axis | version | levels | what a level is |", "|---|---:|---|---|"]
    lines += [f"| {a['name']} | {a['version']} | {', '.join(a['labels'])} {a['unit']} | {a['what']} |" for a in axes]
    lines += ["", "## J / J_ref per level", ""]
    for a in axes:
        lines += [f"**{a['name']}** [{a['unit']}]", "", "| policy | " + " | ".join(a["labels"]) + " |",
                  "|---|" + "---:|" * len(a["labels"])]  # fmt: skip
        for e in summary["entries"]:
            ax = e["axes"][a["name"]]
            cells = ([_n(r) + ("" if ok else " ✗") for r, ok in zip(ax["J_rel"], ax["holds"])] if applies(e, a["name"])
                     else [NOT_APPLICABLE] * len(a["labels"]))  # fmt: skip
            lines.append(f"| {_name(e)} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["✗: the level does not hold.", "", "## Not axes yet", ""]
    lines += [f"- {k}: {v}" for k, v in summary["not_yet_axes"].items()]
    return "\n".join(lines) + "\n"


def _score_cell(summary: dict, e: dict, axis: dict) -> str:
    score = e["axes"][axis["name"]]["score"]
    return NOT_APPLICABLE if score is None else f"{_n(score)} / {breaking_level(summary, e, axis)}"


def _summary_line(summary: dict) -> str:
    dur = "the preset's duration" if summary["duration"] is None else f"{summary['duration']:g} s episodes"
    ref = ", ".join(f"{s} {_n(J)} rad" for s, J in summary["reference_nominal_J"].items())
    return (f"Suite {summary['suite']} (version {summary['suite_version']}, env v{summary['env_version']}, robustness "
            f"scoring version {summary['robustness_scoring_version']}), seeds {', '.join(map(str, summary['seeds']))}, "
            f"{dur}; the reference's nominal J: {ref}.")  # fmt: skip


def to_png(summary: dict) -> bytes:
    """A small plot per axis: J / J_ref against the level (log scale), a line per policy, a cross where a
    level does not hold."""
    from matplotlib.figure import Figure

    axes = summary["axes"]
    cols = min(4, len(axes))
    rows = math.ceil(len(axes) / cols)
    fig = Figure(figsize=(3.2 * cols, 2.6 * rows + 0.6), layout="constrained")
    grid = fig.subplots(rows, cols, squeeze=False)
    handles = {}  # a policy's colour is the same on every axis, also where it skips one it cannot run
    for k, a in enumerate(axes):
        ax = grid[k // cols][k % cols]
        xs = range(len(a["labels"]))
        for i, e in enumerate(summary["entries"]):
            if not applies(e, a["name"]):
                continue
            c = e["axes"][a["name"]]
            (line,) = ax.plot(xs, c["J_rel"], ".-", lw=1, color=f"C{i % 10}", label=_name(e))
            handles.setdefault(i, line)
            bad = [(x, y) for x, y, ok in zip(xs, c["J_rel"], c["holds"]) if not ok]
            if bad:
                ax.plot(*zip(*bad), "x", color=line.get_color(), ms=6)
        ax.set_yscale("log")
        ax.set_xticks(list(xs), a["labels"], fontsize=7, rotation=45)
        ax.set_title(f"{a['name']} [{a['unit']}]", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.tick_params(axis="y", labelsize=7)
    for k in range(len(axes), rows * cols):
        grid[k // cols][k % cols].set_visible(False)
    grid[0][0].set_ylabel("J / J_ref (nominal)", fontsize=8)
    lines = [handles[i] for i in sorted(handles)]
    fig.legend(lines, [h.get_label() for h in lines], loc="outside lower center", ncol=min(6, len(lines)), fontsize=8)
    fig.suptitle(f"robosync robustness, suite {summary['suite']} ({', '.join(summary['scenarios'])}); x: a level "
                 "that does not hold", fontsize=10)  # fmt: skip
    return png_bytes(fig, dpi=100, metadata={"Software": None})


# --- the page ----------------------------------------------------------------------------------
_STYLE = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1280px;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0}th,td{border-bottom:1px solid #ddd;padding:.25em .6em;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#f4f4f4}td svg{vertical-align:middle}
.legend{color:#444;max-width:80em}img{max-width:100%}code{font-size:90%}td.broke{color:#a40000}td.na{color:#888}
"""


def spark(values: list[float], holds: list[bool], width: int = 90, height: int = 26) -> str:
    """An inline SVG of ``values`` (log scale) over the levels, a red dot where a level does not hold."""
    logs = [math.log10(v) for v in values]
    lo, hi = min(logs), max(logs)
    span = hi - lo or 1.0
    pts = [(3 + (width - 6) * k / max(1, len(logs) - 1), height - 3 - (height - 6) * (y - lo) / span)
           for k, y in enumerate(logs)]  # fmt: skip
    line = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
    dots = "".join(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2" fill="#c00"/>' for (x, y), ok in zip(pts, holds) if not ok)
    return (f'<svg class="curve" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img">'
            f'<polyline points="{line}" fill="none" stroke="#1f77b4" stroke-width="1.5"/>{dots}</svg>')  # fmt: skip


def _anchor(spec: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in spec)


def _row(summary: dict, e: dict) -> str:
    a_id = _anchor(e["policy"])
    cells = _cells(summary, e)
    links = (f'<a href="#data-{a_id}">data</a> · <a href="#command-{a_id}">command</a> · <a href="#config">config</a>'
             ' · <a href="robustness.json">json</a>')  # fmt: skip
    return f'<tr data-policy="{html.escape(e["policy"])}">' + "".join(cells) + f"<td>{links}</td></tr>"


def _data(summary: dict, e: dict) -> str:
    a_id = _anchor(e["policy"])
    rows = []
    for a in summary["axes"]:
        c = e["axes"][a["name"]]
        cells = ("".join(f"<td>{_n(r)}{'' if ok else ' ✗'}{f' ({d} div.)' if d else ''}</td>"
                         for r, ok, d in zip(c["J_rel"], c["holds"], c["diverged"])) if applies(e, a["name"])
                 else f'<td colspan="{len(a["labels"])}">not applicable: {html.escape(c["not_applicable"])}</td>')  # fmt: skip
        rows.append(f"<tr><td>{html.escape(a['name'])} [{html.escape(a['unit'])}]: "
                    f"{html.escape(', '.join(a['labels']))}</td>{cells}</tr>")  # fmt: skip
    return (f'<h3 id="data-{a_id}">{html.escape(e["policy"])} (version {html.escape(e["version"])})</h3>'
            f'<p id="command-{a_id}"><code>{html.escape(e["command"])}</code></p>'
            "<table><thead><tr><th>axis: levels</th><th colspan=\"10\">J / J_ref per level (✗: does not hold)</th>"
            "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>")  # fmt: skip


def select(summary: dict, policies) -> dict:
    """``summary`` with only the entries of ``policies`` (in the summary's order)."""
    keep = set(policies)
    return {**summary, "entries": [e for e in summary["entries"] if e["policy"] in keep]}


def section(summary: dict, policies) -> str:
    """The robustness profiles of ``policies`` (a board's rows) as an HTML fragment for the leaderboard's
    page: a table of the axis scores, breaking levels and a small curve per axis (``#robustness``; a row per
    policy with a profile), the rows that have none named, and the curves as one inline PNG."""
    shown = select(summary, policies)
    have = {e["policy"] for e in shown["entries"]}
    missing = [p for p in policies if p not in have]
    head = "".join(f"<th>{html.escape(a['name'])} [{html.escape(a['unit'])}]</th>" for a in summary["axes"])
    rows = "\n".join(_profile_row(shown, e) for e in shown["entries"])
    legend = html.escape(LEGEND.format(factor=summary["hold_factor"], fail=summary["fail_J"])).replace("**", "")
    none = (f'<p id="robustness-missing">No profile yet: {html.escape(", ".join(missing))}.</p>' if missing else "")
    png = base64.b64encode(to_png(shown)).decode() if shown["entries"] else ""
    curves = (f'<img id="robustness-curves" alt="J / J_ref against each axis\'s level, per policy" '
              f'src="data:image/png;base64,{png}">' if png else "")  # fmt: skip
    return f"""<h2 id="robustness-profiles">Robustness</h2>
<p>{html.escape(_summary_line(summary))}</p>
<p class="legend">{legend} A curve: J / J_ref over the levels (log scale), a red dot where a level does not hold.
A row's command reproduces its profile (<code>robosync robustness</code>, whose page has the data per level).</p>
<table id="robustness"><thead><tr><th>policy</th><th>overall</th><th>J/J_ref</th>{head}<th>command</th></tr></thead>
<tbody>
{rows}
</tbody></table>
{_refusals_html(shown)}{none}{curves}
"""


def _value(x: float | None) -> str:
    return "" if x is None else repr(x)


def _refusals_html(summary: dict) -> str:
    """The reasons of the n/a cells, as a list (empty when every policy runs every axis)."""
    items = "".join(f"<li>{html.escape(p)}, {html.escape(', '.join(names))}: {html.escape(reason)}</li>"
                    for p, names, reason in refusals(summary))  # fmt: skip
    return f'<p>Not applicable (n/a):</p><ul id="not-applicable">{items}</ul>' if items else ""


def _cells(summary: dict, e: dict) -> list[str]:
    """A profile's cells: the policy, overall, nominal J/J_ref, then per axis its score / breaking level
    over a small curve."""
    cells = [f"<td>{html.escape(_name(e))}</td>", f'<td data-value="{_value(e["overall"])}">{_overall(summary, e)}</td>',
             f"<td>{_n(e['nominal_J_rel'])}</td>"]  # fmt: skip
    for a in summary["axes"]:
        c = e["axes"][a["name"]]
        if not applies(e, a["name"]):
            cells.append(f'<td class="na" title="{html.escape(c["not_applicable"])}">{NOT_APPLICABLE}</td>')
            continue
        cls = ' class="broke"' if c["breaks_at"] is not None else ""
        cells.append(f"<td{cls}>{_n(c['score'])} / {html.escape(breaking_level(summary, e, a))}<br>"
                     f"{spark(c['J_rel'], c['holds'])}</td>")  # fmt: skip
    return cells


def _profile_row(summary: dict, e: dict) -> str:
    command = f'<td style="white-space:normal;text-align:left"><code>{html.escape(e["command"])}</code></td>'
    return f'<tr data-policy="{html.escape(e["policy"])}">' + "".join(_cells(summary, e)) + command + "</tr>"


def to_html(summary: dict, png: bytes) -> str:
    """The page: the table with a small curve per axis and per-row links to the policy's data (its J / J_ref
    per level), its command and the sweep's config; the PNG inline. One file; nothing is fetched."""
    title = f"robosync robustness (suite {summary['suite']})"
    head = "".join(f"<th>{html.escape(a['name'])} [{html.escape(a['unit'])}]</th>" for a in summary["axes"])
    rows = "\n".join(_row(summary, e) for e in summary["entries"])
    config = "".join(f"<tr><td>{html.escape(a['name'])}</td><td>{a['version']}</td>"
                     f"<td>{html.escape(', '.join(a['labels']))} {html.escape(a['unit'])}</td>"
                     f"<td>{html.escape(a['what'])}</td></tr>" for a in summary["axes"])  # fmt: skip
    not_yet = "".join(f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in summary["not_yet_axes"].items())
    legend = html.escape(LEGEND.format(factor=summary["hold_factor"], fail=summary["fail_J"])).replace("**", "")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_STYLE}</style></head>
<body><h1>{html.escape(title)}</h1>
<p>{html.escape(_summary_line(summary))}</p>
<p class="legend">{legend} A curve: J / J_ref over the levels (log scale), a red dot where a level does not hold.</p>
<table id="robustness"><thead><tr><th>policy</th><th>overall</th><th>J/J_ref</th>{head}<th>links</th></tr></thead><tbody>
{rows}
</tbody></table>
{_refusals_html(summary)}
<h2>Curves</h2>
<img id="curves" alt="J / J_ref against each axis's level, per policy" src="data:image/png;base64,{base64.b64encode(png).decode()}">
<h2 id="config">Config</h2>
<p>{html.escape(_summary_line(summary))}</p>
<table id="axes"><thead><tr><th>axis</th><th>version</th><th>levels</th><th>what a level is</th></tr></thead><tbody>
{config}</tbody></table>
<p>Not axes yet:</p><ul>{not_yet}</ul>
<h2>Data</h2>
{"".join(_data(summary, e) for e in summary["entries"])}
</body></html>
"""


def write_outputs(summary: dict, out: Path) -> None:
    """Every output of ``summary`` into the folder ``out``, each written atomically."""
    out = Path(out)
    png = to_png(summary)
    write_atomic(out / "robustness.json", json.dumps(summary, indent=2) + "\n")
    write_atomic(out / "robustness.md", to_markdown(summary))
    write_atomic(out / "robustness.png", png)
    write_atomic(out / "robustness.html", to_html(summary, png))
