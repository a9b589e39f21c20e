"""A report.document.Report as Markdown (GitHub's tables); figures are the PNG files beside it."""

from __future__ import annotations

from pathlib import Path

from .document import Listing, Report, blocks
from .tables import Table, bold, plain

_SPECIALS = str.maketrans(
    {"|": r"\|", "*": r"\*", "_": r"\_", "`": r"\`", "&": "&amp;", "<": "&lt;", ">": "&gt;"}  # & too: "&lt;" stays text
)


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
    lines += [f"*{escape(n)}*  " for n in table.page_notes()]
    return "\n".join(lines)


def tables_markdown(tables: list[Table]) -> str:
    """Tables as the report's Markdown shows them, one after another (`smva stats --format markdown`)."""
    return "\n\n".join(map(table_markdown, tables)) + "\n"


def _listing(listing: Listing) -> str:
    if not listing.rows:
        return f"**{escape(listing.title)}**: none recorded\n"
    rows = [[escape(v) for v in row] for row in listing.rows]
    return "\n".join(
        [
            f"**{escape(listing.title)}**",
            "",
            *_grid([escape(c) for c in listing.columns], rows, [False] * len(listing.columns)),
            "",
        ]
    )


def _command(cmd: str) -> str:
    return f"```sh\n{cmd}\n```"


def _block(kind: str, value) -> str:
    match kind:
        case "title":
            return f"# {escape(value)}"
        case "meta" | "note":
            return escape(value)
        case "warning":
            return f"> **warning:** {escape(value)}"
        case "heading":
            return f"## {escape(value)}"
        case "table":
            return table_markdown(value)
        case "command":
            return _command(value)
        case "figure":
            return f"### {escape(value.title)}\n\n![{escape(value.title)}]({value.file})\n\n{_command(value.command)}"
        case "listing":
            return _listing(value)
    raise ValueError(f"unknown block {kind!r}")


def render(report: Report, out: Path) -> str:
    """The Markdown twin of the HTML page; images are referenced by file name, relative to `out`."""
    return "\n\n".join(_block(kind, value) for kind, value in blocks(report)) + "\n"
