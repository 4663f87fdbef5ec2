"""Exports: Markdown and HTML (sections), CSV and JSON (records). Every name is escaped for its format.

Markdown links the plots by path; HTML embeds them (base64 PNG), so one HTML file is the whole leaderboard.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from viac_bench.csvsafe import write_rows
from viac_bench.leaderboard.tables import BEST, Cell, Table

FORMATS = ("markdown", "csv", "json", "html")

#: A rendered plot: its name, a caption, the PNG bytes, and the path it was written to (None: in memory).
Plot = tuple[str, str, bytes, Path | None]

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
    return text + (f" {BEST}" if c.best else "")


def _html_cell(c: Cell) -> str:
    text = html_escape(c.text)
    if c.bold:
        text = f"<b>{text}</b>"
    return text + (f" {BEST}" if c.best else "")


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
    out = [f"# Leaderboard: suite {md_escape(meta['suite'])}", ""]
    out += [f"- **{md_escape(k)}**: {md_escape(v)}" for k, v in _meta_lines(meta)]
    for t in tables:
        out += ["", f"## {md_escape(t.title)}", "", md_escape(t.caption), ""]
        out += [n for note in t.notes for n in (f"_{md_escape(note)}_", "")]
        if t.rows:
            out.append("| " + " | ".join(md_escape(c) for c in t.columns) + " |")
            out.append("|" + "---|" * len(t.columns))
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    linked = [p for p in plots if p[3] is not None]
    if linked:
        out += ["", "## Plots", ""]
        for _, caption, _, path in linked:
            assert path is not None
            rel = _relative(path, link_base)
            out += [f"![{md_escape(caption)}]({rel.replace(' ', '%20').replace(')', '%29')})", ""]
    return "\n".join(out).rstrip() + "\n"


def _relative(path: Path, base: Path | None) -> str:
    if base is None:
        return path.as_posix()
    return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()


_CSS = (
    "body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse;margin:1em 0}"
    "td,th{border:1px solid #bbb;padding:.25em .6em;text-align:left}th{background:#eee}"
    "caption{caption-side:top;text-align:left;color:#333;padding:.3em 0}img{max-width:100%}"
)


def html_page(tables: list[Table], meta: Mapping[str, Any], plots: list[Plot]) -> str:
    title = f"Leaderboard: suite {html_escape(meta['suite'])}"
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{title}</title><style>{_CSS}</style></head><body>",
        f"<h1>{title}</h1>",
        "<section id='provenance'><ul>",
    ]
    out += [f"<li><b>{html_escape(k)}</b>: {html_escape(v)}</li>" for k, v in _meta_lines(meta)]
    out.append("</ul></section>")
    for t in tables:
        out.append(f"<section id='{html_escape(t.key)}'><h2>{html_escape(t.title)}</h2>")
        out += [f"<p><i>{html_escape(n)}</i></p>" for n in t.notes]
        if t.rows:
            out.append(f"<table><caption>{html_escape(t.caption)}</caption><thead><tr>")
            out += [f"<th>{html_escape(c)}</th>" for c in t.columns]
            out.append("</tr></thead><tbody>")
            out += ["<tr>" + "".join(f"<td>{_html_cell(c)}</td>" for c in row) + "</tr>" for row in t.rows]
            out.append("</tbody></table>")
        else:
            out.append(f"<p>{html_escape(t.caption)}</p>")
        out.append("</section>")
    if plots:
        out.append("<section id='plots'><h2>Plots</h2>")
        for name, caption, png, _ in plots:
            data = base64.b64encode(png).decode("ascii")
            out.append(
                f"<figure id='plot-{html_escape(name)}'><img alt='{html_escape(caption)}' "
                f"src='data:image/png;base64,{data}'><figcaption>{html_escape(caption)}</figcaption></figure>"
            )
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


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
    rows: list[dict[str, Any]] = [{"table": "meta", "field": k, "value": v} for k, v in _meta_lines(meta)]
    rows += [{"table": t.key, **r} for t in tables for r in t.records]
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
