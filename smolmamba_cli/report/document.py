"""What `smva report`'s page shows, apart from how: a Report (its tables, figures, warnings and provenance)
and `blocks`, its content in reading order. report.page builds one; report.html and report.markdown each
draw the blocks."""

from __future__ import annotations

import dataclasses

from .tables import Table


@dataclasses.dataclass(frozen=True)
class Figure:
    file: str  # a PNG beside the report
    title: str
    command: str  # the command that draws it again


@dataclasses.dataclass(frozen=True)
class Listing:
    """A small table of provenance: plain-text columns and rows."""

    title: str
    columns: list[str]
    rows: list[list[str]]


@dataclasses.dataclass(frozen=True)
class Section:
    """An analysis beyond the paper's tables (the delay axis, ...): its heading, tables, the command that
    prints them, and its figures."""

    heading: str
    tables: list[Table]
    command: str
    figures: list[Figure] = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class Report:
    title: str
    source: str  # the database URL, password hidden
    generated: str  # UTC time
    tables: list[Table]
    tables_command: str  # prints `tables` on the terminal
    markdown_command: str  # prints them as report.md holds them, byte for byte
    latex_command: str
    figures: list[Figure]
    warnings: list[str]
    provenance: list[Listing]
    notes: list[str]
    sections: list[Section] = dataclasses.field(default_factory=list)  # after the figures, in this order


def blocks(report: Report) -> list[tuple[str, object]]:
    """The page's content in reading order, as (kind, value) blocks that each renderer draws the same way.

    Kinds: title, meta, note, heading, warning (str); table (tables.Table); command (str); figure
    (Figure); listing (Listing)."""
    out: list[tuple[str, object]] = [("title", report.title), ("meta", f"From {report.source}, {report.generated}.")]
    out += [("note", n) for n in report.notes]
    if report.warnings:
        out += [("heading", "Warnings"), *(("warning", w) for w in report.warnings)]
    out += [
        ("heading", "Tables"),
        *(("table", t) for t in report.tables),
        ("note", "Reproduce (on the terminal; as Markdown, as this page's Markdown twin holds them; as LaTeX):"),
        ("command", report.tables_command),
        ("command", report.markdown_command),
        ("command", report.latex_command),
    ]
    out += [("heading", "Figures"), *(("figure", f) for f in report.figures)]
    for s in report.sections:
        out += [("heading", s.heading), *(("table", t) for t in s.tables), ("note", "Reproduce:")]
        out += [("command", s.command), *(("figure", f) for f in s.figures)]
    out += [("heading", "Provenance"), *(("listing", x) for x in report.provenance)]
    return out
