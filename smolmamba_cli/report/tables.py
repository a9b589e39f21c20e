"""The one table model that every renderer draws: report.terminal (rich), report.latex, report.html and
report.markdown. The tables themselves are built elsewhere, each from its analysis: report.paper (Tables
1 and 2), report.inference (the paired tests, the rates' intervals), report.power, report.robustness and
report.sequential; a new renderer or a new table goes through this model too.

A Table has a title and captions, optional header groups over its columns, and sections of rows (a
renderer draws a rule between sections). Cells are typed and keep the unrounded numbers; None is a
missing cell. What a table holds, and which cells are bold, is decided where it is built, once, so
renderers only format.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

SUITE_LABELS = {"libero_spatial": "Spatial", "libero_object": "Object", "libero_goal": "Goal", "libero_10": "Long"}
MISSING = "—"  # a missing cell in plain text


# ------------------------------------------------------------------------------------------ cells


@dataclass(frozen=True)
class Text:
    """Plain text (a label, a model or suite name); renderers escape it."""

    text: str


@dataclass(frozen=True)
class Horizon:
    """An execution horizon: N=50; with `at`, a column measured there: @N=50."""

    n: int
    at: bool = False


@dataclass(frozen=True)
class Drop:
    """The label of the row of means at the first minus at the last horizon: N=1→50 drop."""

    first: int
    last: int


@dataclass(frozen=True)
class DiffOf:
    """The header of a paired-difference column: M1−B0 [95% CI]."""

    candidate: str
    baseline: str
    level: float


@dataclass(frozen=True)
class MeanStd:
    """A success rate (%) over seeds: 81.2 ± 6.2."""

    mean: float
    std: float
    bold: bool = False


@dataclass(frozen=True)
class Mean:
    """A number alone, one decimal: a drop, or a mean whose spread is shown elsewhere."""

    value: float
    bold: bool = False


@dataclass(frozen=True)
class Signed:
    """A difference in points, with its confidence interval when there is one: +21.9 [+15.6, +25.0]."""

    value: float
    ci: tuple[float, float] | None = None


@dataclass(frozen=True)
class Rate:
    """A success rate (%) with its interval: 76.4 [73.9, 78.7]."""

    value: float
    low: float
    high: float


@dataclass(frozen=True)
class PValue:
    """A p-value: 0.014, or <0.001."""

    p: float


@dataclass(frozen=True)
class Count:
    """A whole number: trial pairs, discordant pairs."""

    n: int


@dataclass(frozen=True)
class PlusMinus:
    """A CI half-width in points: ±3.9."""

    value: float


Cell = Text | Horizon | Drop | DiffOf | MeanStd | Mean | Signed | Rate | PValue | Count | PlusMinus | None


@dataclass(frozen=True)
class Notation:
    """How a renderer writes the numbers of a cell: plain text (PLAIN) or LaTeX (report.latex). Which digits,
    signs and brackets each kind of number cell shows is decided once, in `number`."""

    formula: Callable[..., str] = lambda text, bold=False: text  # (text, bold) -> a formula (LaTeX: math mode)
    strong: Callable[[str, bool], str] = lambda text, bold: text  # (text, bold) -> text outside a formula
    signed: Callable[[float], str] = lambda x: f"{x:+.1f}"  # a signed one-decimal number
    pm: str = "±"


PLAIN = Notation()


def number(cell: Cell, notation: Notation) -> str:
    """A number cell (MeanStd, Mean, Signed, Rate, PValue, Count, PlusMinus) in a renderer's notation."""
    math, sign = notation.formula, notation.signed
    match cell:
        case MeanStd(mean, std, bold):
            return math(f"{mean:.1f} {notation.pm} {std:.1f}", bold)
        case Mean(value, bold):
            return notation.strong(f"{value:.1f}", bold)
        case Signed(value, ci):
            return math(sign(value)) + ("" if ci is None else " " + math(f"[{sign(ci[0])}, {sign(ci[1])}]"))
        case Rate(value, low, high):
            return math(f"{value:.1f}") + " " + math(f"[{low:.1f}, {high:.1f}]")
        case PValue(p):
            return math("<0.001" if p < 0.001 else f"{p:.3f}")
        case Count(n):
            return str(n)
        case PlusMinus(value):
            return math(f"{notation.pm}{value:.1f}")
    raise TypeError(f"not a table cell: {cell!r}")


def plain(cell: Cell) -> str:
    """A cell as plain text (what the terminal shows, without the bold)."""
    match cell:
        case None:
            return MISSING
        case Text(text):
            return text
        case Horizon(n, at):
            return f"{'@' * at}N={n}"
        case Drop(first, last):
            return f"N={first}→{last} drop"
        case DiffOf(candidate, baseline, level):
            return f"{candidate}−{baseline} [{level:.0%} CI]"
    return number(cell, PLAIN)


def bold(cell: Cell) -> bool:
    return getattr(cell, "bold", False)


# ------------------------------------------------------------------------------------------ tables


@dataclass(frozen=True)
class Column:
    label: Cell
    numeric: bool = True  # right-aligned in the terminal, centred in LaTeX; False for the row labels


@dataclass(frozen=True)
class Group:
    """A header over `span` adjacent columns; `rule` draws a line under it (LaTeX's cmidrule)."""

    label: Cell
    span: int
    rule: bool = False


@dataclass(frozen=True)
class Table:
    name: str  # a short id: LaTeX's label is tab:NAME
    title: str  # plain text, e.g. "Per-suite success rate (%)"
    columns: list[Column]
    sections: list[list[list[Cell]]]  # rows of cells, one per column
    caption: str | None = None  # a short line under the table in the terminal; None: the notes
    description: str = ""  # what a document's caption says after the title (no final full stop)
    groups: list[Group] | None = None  # spans add up to len(columns)
    notes: list[str] = field(default_factory=list)  # full sentences a document's caption adds
    wide: bool = False  # spans both columns of a two-column paper

    def __post_init__(self):
        if self.caption is None:
            object.__setattr__(self, "caption", " ".join(self.notes))

    def page_notes(self) -> list[str]:
        """The lines a page shows under the table: the caption, then the notes; a caption that is only the
        notes joined (the default) is not shown twice."""
        own = self.caption and self.caption != " ".join(self.notes)
        return ([self.caption] if own else []) + self.notes

    def group_of(self, column: int) -> Group | None:
        """The header group above a column, if any."""
        start = 0
        for g in self.groups or []:
            if start <= column < start + g.span:
                return g
            start += g.span
        return None
