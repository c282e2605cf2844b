"""The report as data: one document model that the three renderers (md, tex, html) walk.

Builders fill it from the results; renderers only decide markup. Cell formatting (digits,
the "±", bold, the marks for missing and not-applicable cells) lives here once, parameterised
by a small per-format :class:`Markup`, so the three outputs cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

__all__ = [
    "NA_TEXT",
    "NOT_APPLICABLE_TEXT",
    "Block",
    "Bullets",
    "Cell",
    "Figure",
    "Heading",
    "Markup",
    "Paragraph",
    "Report",
    "Row",
    "Span",
    "Table",
    "format_cell",
    "mark_best",
]

NA_TEXT = "n/a"
"""A cell that should have data and has none (listed under "cells without data")."""
NOT_APPLICABLE_TEXT = "–"
"""A cell undefined by design, as the paper prints it (visual baseline without FT/Tac)."""

CellKind = Literal["value", "delta", "missing", "na", "text"]


@dataclass(frozen=True)
class Cell:
    """One table cell.

    ``value``: a mean (already scaled for display) with optional spread; ``delta``: a signed
    difference with whether the compared finding holds; ``missing``: no data (n/a); ``na``:
    does not apply (–); ``text``: literal text (counts, blanks).
    """

    kind: CellKind
    mean: float | None = None
    std: float | None = None
    digits: int = 1
    bold: bool = False
    partial: bool = False  # from fewer seeds than the protocol
    holds: bool | None = None
    text: str = ""

    @staticmethod
    def value(mean: float, std: float | None, digits: int, partial: bool = False) -> Cell:
        """A mean ± std cell."""
        return Cell("value", mean=mean, std=std, digits=digits, partial=partial)

    @staticmethod
    def delta(diff: float, digits: int) -> Cell:
        """A signed difference; positive means the finding holds, zero as shown is a tie."""
        shown = round(diff, digits)
        return Cell("delta", mean=diff, digits=digits, holds=None if shown == 0 else shown > 0)

    @staticmethod
    def missing() -> Cell:
        """No data where data was expected."""
        return Cell("missing")

    @staticmethod
    def not_applicable() -> Cell:
        """Undefined by design."""
        return Cell("na")

    @staticmethod
    def literal(text: str) -> Cell:
        """Literal text."""
        return Cell("text", text=text)

    def rounded(self) -> float | None:
        """The mean as displayed (what "best" is decided on, so ties look like ties)."""
        return None if self.kind != "value" or self.mean is None else round(self.mean,
                                                                            self.digits)


@dataclass(frozen=True)
class Span:
    """A header cell spanning ``width`` data columns; ``rule`` draws a line under it."""

    text: str
    width: int = 1
    rule: bool = False


@dataclass(frozen=True)
class Row:
    """A labelled table row."""

    label: str
    cells: tuple[Cell, ...]


@dataclass(frozen=True)
class Table:
    """A table: multi-level header over the data columns, flat labels, rows and notes.

    ``header`` rows cover the data columns only (the stub column is separate); the last
    header row has one span per column. ``columns`` are flat one-line labels for formats
    without column spans (Markdown). ``missing`` and ``partial`` describe the cells shown as
    n/a and the cells from fewer seeds, for the report's notes.
    """

    key: str
    title: str
    caption: str
    stub: str
    header: tuple[tuple[Span, ...], ...]
    columns: tuple[str, ...]
    rows: tuple[Row, ...]
    missing: tuple[str, ...] = ()
    partial: tuple[str, ...] = ()
    reference: bool = False  # the paper's numbers, not ours

    def __post_init__(self) -> None:
        width = len(self.columns)
        for level in self.header:
            if sum(s.width for s in level) != width:
                raise ValueError(f"table {self.key}: header spans {level} do not cover "
                                 f"{width} columns")
        for row in self.rows:
            if len(row.cells) != width:
                raise ValueError(f"table {self.key}: row {row.label!r} has {len(row.cells)} "
                                 f"cells, expected {width}")


@dataclass(frozen=True)
class Heading:
    """A section heading (level 1 = the report title)."""

    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    """Plain text (renderers escape it)."""

    text: str


@dataclass(frozen=True)
class Bullets:
    """A bulleted list of plain-text items."""

    items: tuple[str, ...]


@dataclass(frozen=True)
class Figure:
    """A PNG figure; ``filename`` is where formats that link images expect it."""

    key: str
    caption: str
    png: bytes = field(repr=False)
    filename: str


Block = Heading | Paragraph | Bullets | Table | Figure


@dataclass(frozen=True)
class Report:
    """The whole report: a title and blocks in reading order."""

    title: str
    blocks: tuple[Block, ...]

    @property
    def tables(self) -> tuple[Table, ...]:
        """Every table, in order."""
        return tuple(b for b in self.blocks if isinstance(b, Table))

    @property
    def figures(self) -> tuple[Figure, ...]:
        """Every figure, in order."""
        return tuple(b for b in self.blocks if isinstance(b, Figure))


@dataclass(frozen=True)
class Markup:
    """How one output format spells the pieces of a cell."""

    escape: Callable[[str], str]
    bold: Callable[[str], str]
    pm: str
    minus: str
    dagger: str
    holds: str
    fails: str
    tie: str = "="
    na: str = NA_TEXT
    dash: str = NOT_APPLICABLE_TEXT


def format_cell(cell: Cell, mk: Markup) -> str:
    """The cell's text in one format (numbers, spread, bold, marks)."""
    if cell.kind == "missing":
        return mk.na
    if cell.kind == "na":
        return mk.dash
    if cell.kind == "text":
        return mk.escape(cell.text)
    assert cell.mean is not None
    if cell.kind == "delta":
        if cell.holds is None:
            return f"{0.0:.{cell.digits}f} {mk.tie}"
        sign = "+" if cell.holds else mk.minus
        mark = mk.holds if cell.holds else mk.fails
        return f"{sign}{abs(cell.mean):.{cell.digits}f} {mark}"
    text = f"{cell.mean:.{cell.digits}f}"
    if cell.std is not None:
        text += f" {mk.pm} {cell.std:.{cell.digits}f}"
    text = mk.bold(text) if cell.bold else text
    return text + mk.dagger if cell.partial else text


def mark_best(rows: tuple[Row, ...]) -> tuple[Row, ...]:
    """Bold the lowest displayed value of each column (ties all bold).

    A column with fewer than two values has nothing to compare and gets no bold.
    """
    if not rows:
        return rows
    grid = [list(r.cells) for r in rows]
    for j in range(len(grid[0])):
        shown = [c.rounded() for c in (row[j] for row in grid)]
        values = [v for v in shown if v is not None]
        if len(values) < 2:
            continue
        best = min(values)
        for i, v in enumerate(shown):
            if v == best:
                grid[i][j] = replace(grid[i][j], bold=True)
    return tuple(Row(r.label, tuple(cells)) for r, cells in zip(rows, grid, strict=True))
