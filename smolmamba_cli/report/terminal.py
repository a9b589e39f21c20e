"""Tables (report.tables' model) drawn with rich: on the terminal, or as plain text."""

from __future__ import annotations

import io

from rich.console import Console
from rich.markup import escape
from rich.table import Table as RichTable

from ..analysis.stats import Summary
from .inference import summary_tables
from .tables import Table, bold, plain


def _markup(cell) -> str:
    text = escape(plain(cell))
    return f"[bold]{text}[/]" if bold(cell) else text


def rich_table(table: Table) -> RichTable:
    """A header group and its column's label share the column's header, one per line."""
    out = RichTable(title=escape(table.title), caption=escape(table.caption))
    for i, column in enumerate(table.columns):
        group = table.group_of(i)
        header = _markup(column.label)
        if group is not None and group.label is not None:
            header = f"{_markup(group.label)}\n{header}"
        out.add_column(header, justify="right" if column.numeric else "left")
    for s, section in enumerate(table.sections):
        for r, row in enumerate(section):
            out.add_row(*map(_markup, row), end_section=r == len(section) - 1 and s < len(table.sections) - 1)
    return out


def tables(summary: Summary) -> list[RichTable]:
    return [rich_table(t) for t in summary_tables(summary)]


def print_table(console: Console, table: Table | RichTable) -> None:
    table = rich_table(table) if isinstance(table, Table) else table
    out = console
    if not console.is_terminal:  # no screen to fit (a pipe, a file): full width, never wrapped cells
        needed = console.measure(table, options=console.options.update_width(10_000)).maximum
        out = Console(file=console.file, width=max(console.width, needed), color_system=None)
    out.print(table)


def print_tables(console: Console, summary: Summary) -> None:
    for table in tables(summary):
        print_table(console, table)


def render_plain(summary: Summary) -> str:
    """The tables as plain text (no colour or markup), e.g. for tests and logs."""
    buf = io.StringIO()
    print_tables(Console(file=buf, color_system=None, force_terminal=False), summary)
    return buf.getvalue()
