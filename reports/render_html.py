"""HTML renderer: one self-contained page (inline CSS, figure embedded as a data: URI)."""

from __future__ import annotations

import base64
from html import escape

from .model import Bullets, Cell, Figure, Heading, Markup, Paragraph, Report, Table, format_cell

__all__ = ["HTML", "render_html"]


def _escape(text: str) -> str:
    return escape(text, quote=True)


HTML = Markup(escape=_escape, bold=lambda s: f"<strong>{s}</strong>", pm="±", minus="−",
              dagger="†", holds="✓", fails="✗")

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 84rem; margin: 2rem auto;
       padding: 0 1rem; color: #222; line-height: 1.4; }
table { border-collapse: collapse; margin: 0.5rem 0; font-size: 0.9rem; }
th, td { padding: 0.2rem 0.6rem; }
thead tr:first-child th { border-top: 2px solid #222; }
thead tr:last-child th { border-bottom: 1px solid #222; }
tbody tr:last-child td { border-bottom: 2px solid #222; }
th.rule { border-bottom: 1px solid #888; }
td { text-align: right; white-space: nowrap; }
td.label, th.stub { text-align: left; }
td.na, td.missing { color: #999; text-align: center; }
section.table { margin: 1.5rem 0; }
section.paper { color: #555; }
th.stub { border-bottom: 1px solid #222; vertical-align: bottom; }
p.caption { font-size: 0.85rem; color: #555; max-width: 60rem; }
figure img { max-width: 100%; }
"""


def _td(cell: Cell) -> str:
    cls = {"missing": "missing", "na": "na"}.get(cell.kind, "num")
    return f'<td class="{cls}">{format_cell(cell, HTML)}</td>'


def _table(table: Table) -> str:
    head = []
    for level, spans in enumerate(table.header):
        rowspan = f' rowspan="{len(table.header)}"' if len(table.header) > 1 else ""
        cells = ([f'<th class="stub"{rowspan}>{_escape(table.stub)}</th>'] if level == 0
                 else [])
        for s in spans:
            attrs = (f' colspan="{s.width}"' if s.width > 1 else "") + (
                ' class="rule"' if s.rule else "")
            cells.append(f"<th{attrs}>{_escape(s.text)}</th>")
        head.append("<tr>" + "".join(cells) + "</tr>")
    body = ["<tr>" + f'<td class="label">{_escape(r.label)}</td>'
            + "".join(_td(c) for c in r.cells) + "</tr>" for r in table.rows]
    cls = "table paper" if table.reference else "table"
    return "\n".join([
        f'<section class="{cls}" id="table-{_escape(table.key)}">',
        f'<p class="title"><strong>{_escape(table.title)}</strong></p>',
        "<table>", "<thead>", *head, "</thead>", "<tbody>", *body, "</tbody>", "</table>",
        f'<p class="caption">{_escape(table.caption)}</p>', "</section>"])


def _block(block: Heading | Paragraph | Bullets | Table | Figure) -> str:
    match block:
        case Heading(text=text, level=level):
            return f"<h{level}>{_escape(text)}</h{level}>"
        case Paragraph(text=text):
            return f"<p>{_escape(text)}</p>"
        case Bullets(items=items):
            return "<ul>" + "".join(f"<li>{_escape(i)}</li>" for i in items) + "</ul>"
        case Table():
            return _table(block)
        case Figure(key=key, caption=caption, png=png):
            data = base64.b64encode(png).decode("ascii")
            return (f'<figure id="figure-{_escape(key)}"><img alt="{_escape(caption)}" '
                    f'src="data:image/png;base64,{data}"><figcaption>{_escape(caption)}'
                    "</figcaption></figure>")
    raise TypeError(f"unknown block {block!r}")


def render_html(report: Report) -> str:
    """The report as one HTML page with no external resources."""
    body = "\n".join(_block(b) for b in report.blocks)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f"<title>{_escape(report.title)}</title>\n<style>{_CSS}</style>\n</head>\n"
            f"<body>\n{body}\n</body>\n</html>\n")
