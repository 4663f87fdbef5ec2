"""Exports: Markdown and HTML (sections), CSV and JSON (records). Every name is escaped for its format.

A store that ranks several suites (`viac_bench.report.data.load_suites`) gives one section per suite in
every format (`render_suites`): Markdown and HTML a heading per suite over its board; JSON a `suites` list
of the one-suite document (`suite`, `meta`, `tables`); CSV a `suite` column before the one-suite columns.
Each also names the suites left out and why (`skipped_suites`; CSV: rows of table `meta`, field `skipped`).

Markdown links the plots by path; HTML embeds them (base64 PNG) beside their tables, with its style and its
one script (sortable columns) inline, so one HTML file is the whole leaderboard and fetches nothing.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from viac_bench.report.tables import BEST, Cell, Table
from viac_bench.results.csvsafe import write_rows

FORMATS = ("markdown", "csv", "json", "html")

#: A rendered plot: its name, a caption, the PNG bytes, and the path it was written to (None: in memory).
Plot = tuple[str, str, bytes, Path | None]


@dataclass(frozen=True)
class Section:
    """One suite's board in an export of several (`render_suites`)."""

    suite: str
    tables: list[Table]
    meta: Mapping[str, Any]
    plots: list[Plot]


_MD_SPECIAL = re.compile(r"([\\`*_\[\]|<>#~])")


def md_escape(text: str) -> str:
    """Text safe inside a Markdown table cell: no column break (``|``), no code span (backtick), no HTML
    (``<``), no emphasis, no line break."""
    text = " ".join(str(text).splitlines())
    return _MD_SPECIAL.sub(r"\\\1", text)


def html_escape(text: str) -> str:
    return html.escape(" ".join(str(text).splitlines()), quote=True)


def _md_cell(c: Cell) -> str:
    text = md_escape(c.text)
    if c.bold:
        text = f"**{text}**"
    return text + (f" {BEST}" if c.best else "") + (f" {md_escape(c.note)}" if c.note else "")


def _html_cell(c: Cell) -> str:
    text = html_escape(c.text)
    if c.bold:
        text = f"<b>{text}</b>"
    return text + (f" {BEST}" if c.best else "") + (f" {html_escape(c.note)}" if c.note else "")


def _meta_lines(meta: Mapping[str, Any]) -> list[tuple[str, str]]:
    def show(v: Any) -> str:
        if v is None:
            return "\u2014"
        if isinstance(v, Mapping):
            return "; ".join(f"{k}: {show(x)}" for k, x in v.items()) or "\u2014"
        if isinstance(v, list | tuple):
            return ", ".join(show(x) for x in v) or "\u2014"
        return str(v)

    return [(k, show(v)) for k, v in meta.items()]


def markdown(tables: list[Table], meta: Mapping[str, Any], plots: list[Plot], link_base: Path | None) -> str:
    lines = _markdown_section(tables, meta, plots, link_base, f"Leaderboard: suite {meta['suite']}", 1)
    return "\n".join(lines).rstrip() + "\n"


def _markdown_section(
    tables: list[Table],
    meta: Mapping[str, Any],
    plots: list[Plot],
    link_base: Path | None,
    title: str,
    level: int,
) -> list[str]:
    """One suite's board: its heading (`level` #s), provenance, tables and linked plots one level below."""
    h, sub = "#" * level, "#" * (level + 1)
    out = [f"{h} {md_escape(title)}", ""]
    out += [f"- **{md_escape(k)}**: {md_escape(v)}" for k, v in _meta_lines(meta)]
    for t in tables:
        out += ["", f"{sub} {md_escape(t.title)}", "", md_escape(t.caption), ""]
        out += [n for note in t.notes for n in (f"_{md_escape(note)}_", "")]
        if t.rows:
            out.append("| " + " | ".join(md_escape(c) for c in t.columns) + " |")
            out.append("|" + "---|" * len(t.columns))
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    linked = [p for p in plots if p[3] is not None]
    if linked:
        out += ["", f"{sub} Plots", ""]
        for _, caption, _, path in linked:
            assert path is not None
            rel = _relative(path, link_base)
            out += [f"![{md_escape(caption)}]({rel.replace(' ', '%20').replace(')', '%29')})", ""]
    return out


def _relative(path: Path, base: Path | None) -> str:
    if base is None:
        return path.as_posix()
    return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()


#: Which plots stand beside which table in the HTML page (plots of no table close the page).
PLOTS_BESIDE = {
    "normalized": ("aggregate_curve",),
    "final": ("learning_curves",),
    "aggregates": ("performance_profiles", "probability_of_improvement"),
}

_CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1b1b1b;margin:0 auto;
  padding:1.2em 2em 3em;max-width:100em}
h1{margin:.2em 0}h2{margin:.2em 0 .4em;font-size:1.25em}
header p{margin:.15em 0;color:#3b3b3b}
nav{background:#f6f6f6;border:1px solid #ddd;padding:.4em 1.2em;margin:1em 0;display:inline-block}
nav ul{margin:.3em 0;padding-left:1.2em;columns:2;column-gap:3em}
section{border-top:1px solid #ddd;margin-top:1.8em;padding-top:.5em}
.pair{display:flex;flex-wrap:wrap;gap:1.2em 2em;align-items:flex-start}
.table{flex:0 1 auto;min-width:0;max-width:100%;overflow-x:auto}
figure{flex:1 1 26em;margin:0;max-width:100%}
img{max-width:100%;height:auto}
figcaption{color:#444;font-size:.9em}
table{border-collapse:collapse;margin:.3em 0;font-variant-numeric:tabular-nums}
td,th{border:1px solid #c8c8c8;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#eee;white-space:nowrap}
.caption{color:#333;margin:.2em 0 .5em;max-width:70em}
th button{font:inherit;font-weight:bold;background:none;border:0;padding:0;cursor:pointer;color:inherit}
th button::after{content:" \\2195";color:#888}
th[aria-sort=ascending] button::after{content:" \\2191";color:#000}
th[aria-sort=descending] button::after{content:" \\2193";color:#000}
.note{font-style:italic;color:#444}
details{margin-top:1em}summary{cursor:pointer;font-weight:bold}
@media (max-width:45em){body{padding:.6em;font-size:14px}nav{display:block}nav ul{columns:1}
  .pair{display:block}figure{margin-top:.8em}}
@media print{body{max-width:none;padding:0;font-size:9.5pt;color:#000}nav{display:none}
  th button::after{content:""}section{break-before:auto}figure,tr{break-inside:avoid}
  .pair{display:block}.table{overflow:visible}a{color:inherit;text-decoration:none}}
"""

#: Sortable columns (a click sorts by that column; again, the other way; numbers by value, the rest as
#: text, empty cells last) and the provenance unfolded for printing. No network, no library.
_SCRIPT = """
(function () {
  "use strict";
  function number(text) {
    var m = text.trim().match(/^[-+\\u2212]?(\\d+\\.?\\d*|\\.\\d+)(e[-+]?\\d+)?/i);
    return m ? parseFloat(m[0].replace("\\u2212", "-")) : null;
  }
  function empty(text) {
    var t = text.trim();
    return t === "" || t === "\\u2014";
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    var heads = Array.prototype.slice.call(table.tHead.rows[0].cells);
    heads.forEach(function (th, col) {
      var button = document.createElement("button");
      button.type = "button";
      button.textContent = th.textContent;
      button.title = "sort by " + th.textContent;
      th.textContent = "";
      th.appendChild(button);
      button.addEventListener("click", function () {
        var ascending = th.getAttribute("aria-sort") !== "ascending";
        heads.forEach(function (h) { h.removeAttribute("aria-sort"); });
        th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = a.cells[col].textContent, y = b.cells[col].textContent;
          if (empty(x) || empty(y)) { return empty(x) - empty(y); }
          var nx = number(x), ny = number(y), order;
          if (nx !== null && ny !== null) { order = nx - ny; } else { order = x.localeCompare(y); }
          return ascending ? order : -order;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
    table.setAttribute("data-sortable", "ready");
  });
  window.addEventListener("beforeprint", function () {
    document.querySelectorAll("details").forEach(function (d) { d.open = true; });
  });
})();
"""


def _figure(name: str, caption: str, png: bytes) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (
        f"<figure id='plot-{html_escape(name)}'><img alt='{html_escape(caption)}' "
        f"src='data:image/png;base64,{data}'><figcaption>{html_escape(caption)}</figcaption></figure>"
    )


def _summary(meta: Mapping[str, Any]) -> str:
    """The header's one line: what is ranked, how, and from which store."""
    parts = []
    for key, word in (("agents", "agents"), ("tasks", "tasks"), ("seeds", "seeds")):
        if isinstance(meta.get(key), list | tuple):
            parts.append(f"{len(meta[key])} {word}")
    if "normalize" in meta:
        parts.append(f"normalized: {meta['normalize']}")
    if "runs_counted" in meta:
        parts.append(str(meta["runs_counted"]))
    if "store" in meta:
        parts.append(f"store {meta['store']}")
    return " \u00b7 ".join(html_escape(p) for p in parts)


def html_page(tables: list[Table], meta: Mapping[str, Any], plots: list[Plot]) -> str:
    """One self-contained page (plots embedded, style and script inline, nothing fetched): a contents list,
    the headline table and the learning curves first, each plot beside the table it belongs to, sortable
    columns, the provenance folded at the end; readable on a narrow screen and in print."""
    title = f"Leaderboard: suite {html_escape(meta['suite'])}"
    contents, body = _html_section(tables, meta, plots, prefix="", level=2)
    nav = ["<nav aria-label='contents'><b>Contents</b><ul>", *contents[:-1], contents[-1] + "</ul></nav>"]
    return _html_document(title, [f"<header><h1>{title}</h1><p>{_summary(meta)}</p></header>", *nav, *body])


def _html_document(title: str, body: list[str]) -> str:
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{title}</title><style>{_CSS}</style></head><body>",
        *body,
        f"<script>{_SCRIPT}</script></body></html>",
    ]
    return "\n".join(x for x in out if x) + "\n"


def _html_section(
    tables: list[Table], meta: Mapping[str, Any], plots: list[Plot], prefix: str, level: int
) -> tuple[list[str], list[str]]:
    """One suite's board as the contents list's items and the page's sections (headings `<h{level}>`);
    every id starts with `prefix`, so several suites' boards share one page."""
    by_name = {p[0]: p for p in plots}
    placed = {name for names in PLOTS_BESIDE.values() for name in names if name in by_name}
    rest = [p for p in plots if p[0] not in placed]
    h = f"h{level}"
    pre = html_escape(prefix)
    contents = [f"<li><a href='#{pre}{html_escape(t.key)}'>{html_escape(t.title)}</a></li>" for t in tables]
    if rest:
        contents.append(f"<li><a href='#{pre}plots'>More plots</a></li>")
    contents.append(f"<li><a href='#{pre}provenance'>Provenance</a></li>")
    out = []
    for t in tables:
        key = pre + html_escape(t.key)
        out.append(f"<section id='{key}'><{h}>{html_escape(t.title)}</{h}>")
        # the caption as a paragraph over the table and its plots: it wraps to the page, not to the table
        out.append(f"<p class='caption' id='caption-{key}'>{html_escape(t.caption)}</p>")
        out += [f"<p class='note'>{html_escape(n)}</p>" for n in t.notes]
        beside = [by_name[name] for name in PLOTS_BESIDE.get(t.key, ()) if name in by_name]
        out.append("<div class='pair'>" if beside else "")
        if t.rows:
            out.append(f"<div class='table'><table class='sortable' aria-describedby='caption-{key}'>")
            out.append(
                "<thead><tr>" + "".join(f"<th>{html_escape(c)}</th>" for c in t.columns) + "</tr></thead>"
            )
            out.append("<tbody>")
            out += ["<tr>" + "".join(f"<td>{_html_cell(c)}</td>" for c in row) + "</tr>" for row in t.rows]
            out.append("</tbody></table></div>")
        out += [_figure(pre + name, caption, png) for name, caption, png, _ in beside]
        out.append("</div></section>" if beside else "</section>")
    if rest:
        out.append(f"<section id='{pre}plots'><{h}>More plots</{h}><div class='pair'>")
        out += [_figure(pre + name, caption, png) for name, caption, png, _ in rest]
        out.append("</div></section>")
    out.append(
        f"<section id='{pre}provenance'><details><summary>Provenance: store, budgets, seeds, package "
        "versions, "
    )
    out.append("git commits and hosts</summary><ul>")
    out += [f"<li><b>{html_escape(k)}</b>: {html_escape(v)}</li>" for k, v in _meta_lines(meta)]
    out.append("</ul></details></section>")
    return contents, out


def json_doc(tables: list[Table], meta: Mapping[str, Any]) -> str:
    doc = {
        "meta": dict(meta),
        "tables": [
            {"key": t.key, "title": t.title, "caption": t.caption, "notes": t.notes, "records": t.records}
            for t in tables
        ],
    }
    return json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n"


def csv_doc(tables: list[Table], meta: Mapping[str, Any]) -> str:
    """One CSV of every table's records: a ``table`` column, then the union of the tables' fields. The
    provenance comes first as rows of table ``meta`` (``field``, ``value``), so the file names its store,
    budgets, seeds and versions and still parses with any CSV reader."""
    return _csv_text(_csv_rows(tables, meta))


def _csv_rows(tables: list[Table], meta: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = [{"table": "meta", "field": k, "value": v} for k, v in _meta_lines(meta)]
    return rows + [{"table": t.key, **r} for t in tables for r in t.records]


def _csv_text(rows: list[dict[str, Any]]) -> str:
    """`rows` under the union of their fields, in order of first appearance."""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    write_rows(buf, fields, rows)  # cells a spreadsheet would run as formulas are neutralized
    return buf.getvalue()


def render(
    fmt: str, tables: list[Table], meta: Mapping[str, Any], plots: list[Plot], link_base: Path | None = None
) -> str:
    if fmt == "markdown":
        return markdown(tables, meta, plots, link_base)
    if fmt == "html":
        return html_page(tables, meta, plots)
    if fmt == "json":
        return json_doc(tables, meta)
    if fmt == "csv":
        return csv_doc(tables, meta)
    raise ValueError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")


def _slug(suite: str) -> str:
    """A suite's name as an HTML id part (letters, digits, `-` and `_`)."""
    return re.sub(r"[^A-Za-z0-9_-]", "-", suite)


def render_suites(
    fmt: str, sections: Sequence[Section], skipped: Mapping[str, str], link_base: Path | None = None
) -> str:
    """Several suites' boards in one export, one section per suite in their order (see the module
    docstring); `skipped` names each suite left out and why. One section is `render`'s export."""
    names = [s.suite for s in sections]
    if fmt == "markdown":
        out = [f"# Leaderboard: suites {md_escape(', '.join(names))}", ""]
        out += (
            [f"- **{md_escape(k)}**: {md_escape(v)}" for k, v in _meta_lines({"skipped_suites": skipped})]
            if skipped
            else []
        )
        for s in sections:
            out += [""] + _markdown_section(s.tables, s.meta, s.plots, link_base, f"Suite {s.suite}", 2)
        return "\n".join(out).rstrip() + "\n"
    if fmt == "html":
        title = f"Leaderboard: suites {html_escape(', '.join(names))}"
        head = [f"<header><h1>{title}</h1>"]
        head += [f"<p>{html_escape(s.suite)}: {_summary(s.meta)}</p>" for s in sections]
        head += [f"<p>skipped suite {html_escape(k)}: {html_escape(v)}</p>" for k, v in skipped.items()]
        head.append("</header>")
        nav, body = ["<nav aria-label='contents'><b>Contents</b><ul>"], []
        for s in sections:
            prefix = f"{_slug(s.suite)}-"
            contents, part = _html_section(s.tables, s.meta, s.plots, prefix=prefix, level=3)
            nav += [
                f"<li><a href='#suite-{html_escape(_slug(s.suite))}'>Suite {html_escape(s.suite)}</a><ul>"
            ]
            nav += [*contents, "</ul></li>"]
            body += [
                f"<section id='suite-{html_escape(_slug(s.suite))}'><h2>Suite {html_escape(s.suite)}</h2>"
            ]
            body += [*part, "</section>"]
        nav.append("</ul></nav>")
        return _html_document(title, [*head, *nav, *body])
    if fmt == "json":
        doc = {
            "suites": [{"suite": s.suite, **json.loads(json_doc(s.tables, s.meta))} for s in sections],
            "skipped_suites": dict(skipped),
        }
        return json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n"
    if fmt == "csv":
        rows: list[dict[str, Any]] = []
        for s in sections:
            rows += [{"suite": s.suite, **r} for r in _csv_rows(s.tables, s.meta)]
        rows += [{"suite": k, "table": "meta", "field": "skipped", "value": v} for k, v in skipped.items()]
        return _csv_text(rows)
    raise ValueError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
