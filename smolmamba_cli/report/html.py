"""A report.document.Report as one self-contained HTML page: styles inline, figures as base64 PNG data URIs,
no script and no reference to anything outside the file, so it opens offline and can be mailed as is."""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path

from .document import Listing, Report, blocks
from .tables import Table, bold, plain

STYLE = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1d1d1f; margin: 2em auto;
       max-width: 1100px; padding: 0 1.5em; }
h1 { font-size: 1.6em; margin-bottom: .2em; } h2 { margin-top: 2em; border-bottom: 1px solid #ddd; }
.meta { color: #666; }
table { border-collapse: collapse; margin: 1em 0; font-variant-numeric: tabular-nums; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .4em; }
th, td { padding: .3em .7em; border-bottom: 1px solid #eee; vertical-align: top; }
thead th { border-bottom: 2px solid #999; } tbody + tbody { border-top: 2px solid #999; }
th.group { border-bottom: 1px solid #999; text-align: center; }
.num { text-align: right; white-space: nowrap; } .label { text-align: left; }
.note { color: #555; font-size: .92em; margin: .2em 0; }
.warning { background: #fff6e0; border-left: 4px solid #e0a000; padding: .4em .8em; margin: .3em 0; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-weight: 600; margin-bottom: .4em; }
pre { background: #f5f5f7; padding: .6em .8em; overflow-x: auto; white-space: pre-wrap; word-break: break-all; }
.listing td { font-size: .9em; }
"""


def _cell(cell, tag: str, numeric: bool, extra: str = "") -> str:
    text = escape(plain(cell))
    if bold(cell):
        text = f"<strong>{text}</strong>"
    return f'<{tag} class="{"num" if numeric else "label"}"{extra}>{text}</{tag}>'


def table_html(table: Table) -> str:
    """A table of report.tables: header groups as a first header row (colspan), a <tbody> per section."""
    head = []
    if table.groups:
        row = "".join(
            f'<th class="group" colspan="{g.span}">{escape(plain(g.label)) if g.label else ""}</th>'
            for g in table.groups
        )
        head.append(f"<tr>{row}</tr>")
    head.append("<tr>" + "".join(_cell(c.label, "th", c.numeric) for c in table.columns) + "</tr>")
    bodies = [
        "<tbody>"
        + "".join(
            "<tr>" + "".join(_cell(v, "td", col.numeric) for v, col in zip(row, table.columns, strict=True)) + "</tr>"
            for row in section
        )
        + "</tbody>"
        for section in table.sections
    ]
    notes = "".join(f'<p class="note">{escape(n)}</p>' for n in table.page_notes())
    return (
        f'<table id="table-{escape(table.name)}"><caption>{escape(table.title)}</caption>'
        f"<thead>{''.join(head)}</thead>{''.join(bodies)}</table>{notes}"
    )


def _listing(listing: Listing) -> str:
    head = "".join(f"<th>{escape(c)}</th>" for c in listing.columns)
    rows = "".join("<tr>" + "".join(f"<td>{escape(v)}</td>" for v in row) + "</tr>" for row in listing.rows)
    empty = "" if listing.rows else '<p class="note">none recorded</p>'
    return (
        f'<table class="listing"><caption>{escape(listing.title)}</caption><thead><tr>{head}</tr></thead>'
        f"<tbody>{rows}</tbody></table>{empty}"
    )


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{escape(alt)}" src="data:image/png;base64,{data}">'


def _command(cmd: str) -> str:
    return f"<pre><code>{escape(cmd)}</code></pre>"


def _block(kind: str, value, out: Path) -> str:
    match kind:
        case "title":
            return f"<h1>{escape(value)}</h1>"
        case "meta" | "note" | "warning":
            return f'<p class="{kind}">{escape(value)}</p>'
        case "heading":
            return f"<h2>{escape(value)}</h2>"
        case "table":
            return table_html(value)
        case "command":
            return _command(value)
        case "figure":
            return (
                f"<figure><figcaption>{escape(value.title)}</figcaption>{_image(out / value.file, value.title)}"
                f"{_command(value.command)}</figure>"
            )
        case "listing":
            return _listing(value)
    raise ValueError(f"unknown block {kind!r}")


def render(report: Report, out: Path) -> str:
    """The page; the figures' PNGs are read from `out`, where page.build wrote them."""
    body = "\n".join(_block(kind, value, out) for kind, value in blocks(report))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(report.title)}</title><style>{STYLE}</style></head>\n<body>\n{body}\n</body></html>\n"
    )
