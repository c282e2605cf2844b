"""Markdown renderer (GitHub-flavoured: pipe tables, flat column labels)."""

from __future__ import annotations

from .model import Bullets, Figure, Heading, Markup, Paragraph, Report, Table, format_cell

__all__ = ["MARKDOWN", "render_markdown"]


def _escape(text: str) -> str:
    # Only what would change the meaning inside a paragraph or a pipe-table cell.
    for ch in ("\\", "|", "*", "_", "`"):
        text = text.replace(ch, "\\" + ch)
    return text


MARKDOWN = Markup(escape=_escape, bold=lambda s: f"**{s}**", pm="±", minus="−", dagger="†",
                  holds="✓", fails="✗")


def _table(table: Table) -> str:
    head = [table.stub, *table.columns]
    lines = [f"**{_escape(table.title)}**", "",
             "| " + " | ".join(_escape(h) for h in head) + " |",
             "| :--- |" + " ---: |" * len(table.columns)]
    for row in table.rows:
        cells = [_escape(row.label), *(format_cell(c, MARKDOWN) for c in row.cells)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"*{_escape(table.caption)}*"]
    return "\n".join(lines)


def render_markdown(report: Report) -> str:
    """The report as Markdown; the figure is linked as a file beside it."""
    parts = []
    for block in report.blocks:
        match block:
            case Heading(text=text, level=level):
                parts.append(f"{'#' * level} {_escape(text)}")
            case Paragraph(text=text):
                parts.append(_escape(text))
            case Bullets(items=items):
                parts.append("\n".join(f"- {_escape(i)}" for i in items))
            case Table():
                parts.append(_table(block))
            case Figure(caption=caption, filename=filename):
                parts.append(f"![{_escape(caption)}]({filename})\n\n*{_escape(caption)}*")
    return "\n\n".join(parts) + "\n"
