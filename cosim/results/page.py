"""``results/index.html``: the first look at a run without reading files.

One static HTML file beside the run's PNGs (``emla-cosim run`` writes it): the paper's
Table II with ours beside it, the scenario's criteria with the measured values, every
plot, the command that made it and the versions of what ran.  Made with the standard
library (``html.escape`` and string formatting): the page is a few tables and images, a
template engine would add a dependency and nothing the page needs.  The page has no
script, no external resource and no inline event handler, so it loads the same from a
file, a CI artifact or a web server.
"""

from __future__ import annotations

import html
import math
import platform
import shlex
import sys
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol, TypeAlias

from cosim.base.fsio import StrPath, write_text
from cosim.results.metrics import Windows
from cosim.results.styles import CAPTIONS
from cosim.results.table import (
    EXTRA_ROWS,
    PAPER_COLUMNS,
    PAPER_TABLE,
    describe_windows,
    table_rows,
)


class ScenarioFacts(Protocol):
    """What the page reads of a scenario (a ``cosim.experiment.scenario.Scenario``)."""

    @property
    def name(self) -> str: ...
    @property
    def path(self) -> Path | None: ...
    @property
    def description(self) -> str: ...
    @property
    def duration(self) -> float: ...
    @property
    def step_size(self) -> float: ...
    @property
    def algorithm(self) -> str: ...
    @property
    def windows(self) -> Windows | None: ...
    def criteria_for(self, controller: str) -> dict[str, Any]: ...


#: ``run_scenario``'s results: {controller: (recording, metrics, failed criteria)}
Results: TypeAlias = "Mapping[str, tuple[object, Mapping[str, Any], Sequence[str]]]"

PAGE = "index.html"
#: the distributions whose versions the page names
VERSIONED = ("emla-cosim", "fmpy", "pythonfmu", "numpy", "scipy", "matplotlib")

_CSS = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1500px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #eee; }
.pass { color: #176317; font-weight: bold; }
.fail { color: #a11; font-weight: bold; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
code, pre { background: #f4f4f4; padding: 0.1em 0.3em; }
"""


def _num(value: object) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "&ndash;"
    if isinstance(value, (int, float)):
        return f"{value:.4g}"
    return html.escape(str(value))


def _versions() -> list[tuple[str, str]]:
    out = [("Python", platform.python_version())]
    for dist in VERSIONED:
        try:
            out.append((dist, metadata.version(dist)))
        except metadata.PackageNotFoundError:
            out.append((dist, "not installed"))
    return out


def table_html(ours: Mapping[str, Mapping[str, object]], windows: Windows | None = None) -> str:
    """The paper's Table II with ours beside it, then our further figures (HTML)."""
    labels = list(ours)
    head = "".join(
        (
            f"<th>paper {html.escape(lab)}</th>"
            if lab in PAPER_COLUMNS
            else "<th>(not in the paper)</th>"
        )
        + f"<th>ours {html.escape(lab)}</th>"
        for lab in labels
    )
    rows = [f'<table id="table-ii"><tr><th>Convergence criteria</th>{head}</tr>']
    for key, label, pkey in table_rows(ours):
        cells = []
        for lab in labels:
            # the paper's figure beside the paper's two controllers only (DRS-BLF-I is ours)
            paper = PAPER_TABLE[pkey][PAPER_COLUMNS[lab]] if lab in PAPER_COLUMNS else None
            cells.append(
                f'<td class="num">{_num(paper) if paper is not None else "&mdash;"}</td>'
                f'<td class="num">{_num(ours[lab].get(key))}</td>'
            )
        rows.append(f"<tr><td>{html.escape(label)}</td>{''.join(cells)}</tr>")
    for label, key in EXTRA_ROWS:
        extra = "".join(
            f'<td class="num"></td><td class="num">{_num(ours[lab].get(key))}</td>'
            for lab in labels
        )
        rows.append(f"<tr><td>{html.escape(label)}</td>{extra}</tr>")
    rows.append("</table>")
    if windows is not None:
        rows.append(f"<p>Windows: {html.escape(describe_windows(windows))}</p>")
    return "\n".join(rows)


def gains_html(scn: ScenarioFacts, results: Results, labels: Mapping[str, str]) -> str:
    """Which gains each controller ran with: the gains files applied (the scenario's, then
    ``--gains``), with the tuning seed and the interface they record, or none."""
    rows = [
        '<table id="gains"><tr><th>controller</th><th>gains file</th><th>tuning seed</th>'
        "<th>tuned for</th></tr>"
    ]
    sources: Mapping[str, Sequence[Any]] = getattr(scn, "gain_sources", {})
    for c in results:
        lab = html.escape(labels.get(c, c))
        files = sources.get(c, [])
        if not files:
            rows.append(
                f"<tr><td>{lab}</td><td>none: the FMU's defaults and the scenario's values"
                "</td><td></td><td></td></tr>"
            )
        for g in files:
            seed = "" if g.seed is None else str(g.seed)
            rows.append(
                f"<tr><td>{lab}</td><td><code>{html.escape(str(g.source))}</code></td>"
                f'<td class="num">{html.escape(seed)}</td>'
                f"<td>{html.escape(str(g.interface or ''))}</td></tr>"
            )
    rows.append("</table>")
    return "\n".join(rows)


def criteria_html(scn: ScenarioFacts, results: Results, labels: Mapping[str, str]) -> str:
    """One table per controller: criterion, bound, measured, pass/fail."""
    parts = []
    for c, (_, figs, failed) in results.items():
        crit = scn.criteria_for(c)
        verdict = (
            '<span class="pass">passed</span>' if not failed else '<span class="fail">FAILED</span>'
        )
        parts.append(f"<h3>{html.escape(labels.get(c, c))}: {verdict}</h3>")
        if not crit:
            parts.append("<p>No criteria for this controller.</p>")
            continue
        rows = [
            '<table class="criteria"><tr><th>criterion</th><th>bound (upper)</th>'
            "<th>measured</th><th></th></tr>"
        ]
        for key, bound in crit.items():
            val = figs.get(key)
            ok = isinstance(val, (int, float)) and val <= bound
            mark = '<span class="pass">pass</span>' if ok else '<span class="fail">fail</span>'
            rows.append(
                f"<tr><td><code>{html.escape(key)}</code></td>"
                f'<td class="num">{_num(bound)}</td><td class="num">{_num(val)}</td>'
                f"<td>{mark}</td></tr>"
            )
        rows.append("</table>")
        for note in figs.get("criteria_not_applied", ()):
            rows.append(f"<p>{html.escape(str(note))}</p>")
        parts.append("\n".join(rows))
    return "\n".join(parts)


def write_results_page(
    out_dir: StrPath,
    scn: ScenarioFacts,
    results: Results,
    plots: Iterable[StrPath],
    *,
    labels: Mapping[str, str],
    argv: Sequence[str] | None = None,
) -> Path:
    """Write ``out_dir/index.html`` for the results of ``run_scenario``; return its path.

    ``plots``: the PNG paths (shown in this order, by their names relative to the page;
    they must be in ``out_dir``); ``argv``: the command line (default ``sys.argv``).
    """
    out_dir = Path(out_dir)
    ours = {labels.get(c, c): figs for c, (_, figs, _) in results.items()}
    argv = list(sys.argv if argv is None else argv)
    if argv and Path(argv[0]).name in ("cli.py", "__main__.py"):
        argv[0] = "emla-cosim"
    elif argv:
        argv[0] = Path(argv[0]).name
    figs = []
    for p in plots:
        p = Path(p)
        rel = (
            p.relative_to(out_dir)
            if p.is_absolute() and p.is_relative_to(out_dir)
            else Path(p.name)
        )
        kind = rel.stem.rpartition("_")[2]  # <prefix>_<kind>.png (cosim.results.plots)
        caption = CAPTIONS.get(kind, "")
        figs.append(
            f'<figure><img src="{html.escape(rel.as_posix())}" '
            f'alt="{html.escape(caption or rel.stem)}"><figcaption><b>{html.escape(rel.name)}</b>'
            f"{': ' + html.escape(caption) if caption else ''}</figcaption></figure>"
        )
    recordings = sorted(q.name for q in out_dir.glob(f"{scn.name}_*.npz"))
    versions = "".join(
        f"<tr><td>{html.escape(n)}</td><td>{html.escape(v)}</td></tr>" for n, v in _versions()
    )
    title = f"emla-cosim: scenario {scn.name}"
    body = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{html.escape(title)}</h1>
<p>{html.escape(scn.description or str(scn.path))}; {html.escape(str(scn.duration))} s at
{html.escape(f"{scn.step_size:g}")} s steps, {html.escape(scn.algorithm)} master,
{html.escape(", ".join(labels.get(c, c) for c in results))}.</p>
<h2>Table II: the paper's figures beside ours</h2>
{table_html(ours, scn.windows)}
<h2>The gains behind these figures</h2>
{gains_html(scn, results, labels)}
<h2>Criteria (scenario {html.escape(scn.name)})</h2>
{criteria_html(scn, results, labels)}
<h2>Plots</h2>
{"".join(figs) or "<p>No plots (--no-plots).</p>"}
<h2>How this was made</h2>
<p>Command: <code>{html.escape(shlex.join(argv))}</code></p>
<p>Recordings beside this page: {html.escape(", ".join(recordings) or "none")};
metrics: <code>{html.escape(scn.name)}_metrics.json</code>.</p>
<table id="versions"><tr><th>software</th><th>version</th></tr>{versions}</table>
</body>
</html>
"""
    path = out_dir / PAGE
    write_text(path, body)
    return path
