"""A report.page.Report as Markdown (GitHub's tables); figures are the PNG files beside it."""

from __future__ import annotations

from pathlib import Path

from .page import Listing, Report
from .tables import Table, bold, plain

_SPECIALS = str.maketrans({"|": r"\|", "*": r"\*", "_": r"\_", "`": r"\`", "<": "&lt;", ">": "&gt;"})


def escape(text: str) -> str:
    """Text safe inside a Markdown table cell or paragraph."""
    return str(text).translate(_SPECIALS).replace("\n", " ")


def _cell(cell) -> str:
    text = escape(plain(cell))
    return f"**{text}**" if bold(cell) else text


def _grid(header: list[str], rows: list[list[str]], numeric: list[bool]) -> list[str]:
    rule = ["---:" if n else ":---" for n in numeric]
    return ["| " + " | ".join(r) + " |" for r in [header, rule, *rows]]


def table_markdown(table: Table) -> str:
    """Markdown has no spanning header: a column's group (N=50) joins its label, as on the terminal."""
    header = []
    for i, column in enumerate(table.columns):
        group = table.group_of(i)
        label = _cell(column.label)
        header.append(f"{escape(plain(group.label))} {label}" if group is not None and group.label else label)
    rows = [[_cell(v) for v in row] for section in table.sections for row in section]
    lines = [f"**{escape(table.title)}**", "", *_grid(header, rows, [c.numeric for c in table.columns]), ""]
    lines += [f"*{escape(n)}*  " for n in [table.caption, *table.notes]]
    return "\n".join(lines)


def _listing(listing: Listing) -> str:
    if not listing.rows:
        return f"**{escape(listing.title)}**: none recorded\n"
    rows = [[escape(v) for v in row] for row in listing.rows]
    return "\n".join([f"**{escape(listing.title)}**", "",
                      *_grid([escape(c) for c in listing.columns], rows, [False] * len(listing.columns)), ""])


def _command(cmd: str) -> str:
    return f"```sh\n{cmd}\n```"


def render(report: Report, out: Path) -> str:
    """The Markdown twin of the HTML page; images are referenced by file name, relative to `out`."""
    parts = [f"# {escape(report.title)}", f"From {escape(report.source)}, {escape(report.generated)}."]
    parts += [escape(n) for n in report.notes]
    if report.warnings:
        parts.append("## Warnings")
        parts += [f"> **warning:** {escape(w)}" for w in report.warnings]
    parts.append("## Tables")
    parts += [table_markdown(t) for t in report.tables]
    parts += ["Reproduce (terminal; the LaTeX of the paper below):", _command(report.tables_command),
              _command(report.latex_command), "## Figures"]
    for fig in report.figures:
        parts += [f"### {escape(fig.title)}", f"![{escape(fig.title)}]({fig.file})", _command(fig.command)]
    parts.append("## Provenance")
    parts += [_listing(x) for x in report.provenance]
    return "\n\n".join(parts) + "\n"
