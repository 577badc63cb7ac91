"""The report's two documents: ``REPORT.md`` and a self-contained ``report.html``.

The HTML page has no outside reference: its style sheet is inline and every figure is a
``data:image/png;base64`` URI, so the one file can be mailed or archived as it is.
"""

from __future__ import annotations

import base64
import datetime
import html
from collections.abc import Sequence
from pathlib import Path

from ucmesl_cli._version import __version__
from ucmesl_cli.experiments.claims import FAILS, HOLDS, Claim
from ucmesl_cli.experiments.report_tables import ReportTable

CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1400px;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:13px}
th,td{border-bottom:1px solid #ccc;padding:3px 8px;text-align:right;vertical-align:top}
th:first-child,td:first-child,th:nth-child(2),td:nth-child(2){text-align:left}
.paper{color:#777}.ci{color:#555;font-size:11px}
.holds{color:#1a7f37;font-weight:bold}.fails{color:#cf222e;font-weight:bold}
.not-tested{color:#777}table.claims td,table.claims th{text-align:left}img{max-width:100%;border:1px solid #ddd}
figure{margin:1.5em 0}figcaption{font-weight:bold;margin-bottom:.3em}"""


def _md_cell(lines: list[str], bold: bool) -> str:
    text = [line.replace("|", "\\|") for line in lines]
    if bold and text:
        text[0] = f"**{text[0]}**"
    return "<br>".join(text)


def _md_table(t: ReportTable) -> list[str]:
    out = [f"### {t.title}", "", "| " + " | ".join(t.header) + " |",
           "|" + "|".join("---" for _ in t.header) + "|"]
    out += ["| " + " | ".join(_md_cell(c.lines, c.bold) for c in row) + " |" for row in t.rows]
    if t.note:
        out += ["", t.note]
    out += ["", f"CSV: `tables/{t.name}.csv`, LaTeX: `tables/{t.name}.tex`", ""]
    return out


def _claims_md(claims: Sequence[Claim]) -> list[str]:
    n = {v: sum(c.verdict == v for c in claims) for v in (HOLDS, FAILS)}
    out = ["## Claims of the paper", "",
           f"{n[HOLDS]} hold, {n[FAILS]} fail, {len(claims) - n[HOLDS] - n[FAILS]} not tested "
           "(point estimates; see the intervals in the tables).", "",
           "| where | claim | verdict | our numbers |", "|---|---|---|---|"]
    out += [f"| {c.source} | {c.text} | **{c.verdict}** | {c.evidence.replace('|', '/')} |"
            for c in claims]
    return [*out, ""]


def write_markdown(path: Path, inputs: Sequence[str], tables: Sequence[ReportTable],
                   claims: Sequence[Claim], figures: Sequence[tuple[str, Path]]) -> Path:
    """``REPORT.md``: inputs, claims, tables and links to the figures (relative paths)."""
    out = ["# UC-MESL study report", "",
           f"Written by ucmesl {__version__} on {datetime.date.today().isoformat()} from:", ""]
    out += [f"* `{p}`" for p in inputs]
    out += ["", *_claims_md(claims), "## Tables", ""]
    for t in tables:
        out += _md_table(t)
    if figures:
        out += ["## Figures", ""]
        out += [f"![{title}]({p.as_posix()})\n" for title, p in figures]
    path.write_text("\n".join(out) + "\n")
    return path


def _html_cell(tag: str, lines: list[str], bold: bool) -> str:
    parts = []
    for i, line in enumerate(lines):
        text = html.escape(line)
        if i == 0:
            parts.append(f"<b>{text}</b>" if bold else text)
        else:
            cls = "paper" if line.startswith("paper") else "ci"
            parts.append(f'<span class="{cls}">{text}</span>')
    return f"<{tag}>{'<br>'.join(parts)}</{tag}>"


def write_html(path: Path, inputs: Sequence[str], tables: Sequence[ReportTable],
               claims: Sequence[Claim], figures: Sequence[tuple[str, Path]]) -> Path:
    """``report.html``: the same content as REPORT.md with every figure embedded."""
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           "<title>UC-MESL study report</title>", f"<style>{CSS}</style></head><body>",
           "<h1>UC-MESL study report</h1>",
           f"<p>Written by ucmesl {e(__version__)} on {datetime.date.today().isoformat()} "
           "from:</p><ul>", *(f"<li><code>{e(p)}</code></li>" for p in inputs), "</ul>",
           "<h2>Claims of the paper</h2><table class=\"claims\"><tr><th>where</th><th>claim</th>"
           "<th>verdict</th><th>our numbers</th></tr>"]
    for c in claims:
        cls = c.verdict.replace(" ", "-")
        out.append(f'<tr><td>{e(c.source)}</td><td>{e(c.text)}</td>'
                   f'<td class="{cls}">{e(c.verdict)}</td><td>{e(c.evidence)}</td></tr>')
    out += ["</table>", "<h2>Tables</h2>"]
    for t in tables:
        out.append(f'<h3 id="{e(t.name)}">{e(t.title)}</h3><table><tr>'
                   + "".join(f"<th>{e(h)}</th>" for h in t.header) + "</tr>")
        out += ["<tr>" + "".join(_html_cell("td", c.lines, c.bold) for c in row) + "</tr>"
                for row in t.rows]
        out.append(f"</table><p>{e(t.note)}</p>")
    if figures:
        out.append("<h2>Figures</h2>")
    for title, p in figures:
        data = base64.b64encode(Path(p).read_bytes()).decode("ascii")
        out.append(f'<figure><figcaption>{e(title)}</figcaption>'
                   f'<img alt="{e(title)}" src="data:image/png;base64,{data}"></figure>')
    out.append("</body></html>")
    path.write_text("\n".join(out) + "\n")
    return path
