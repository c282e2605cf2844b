"""LaTeX renderer: a standalone document whose tables are booktabs ``tabular`` blocks.

Each table sits in a ``center`` environment (not a float, so the paper's "Table II" titles
are kept and nothing is renumbered) and can be pasted into a paper as it is. Packages:
geometry, fontenc, inputenc, booktabs, graphicx, amssymb (all in any TeX Live).
"""

from __future__ import annotations

from .model import Bullets, Figure, Heading, Markup, Paragraph, Report, Table, format_cell

__all__ = ["LATEX", "render_latex"]

_ESCAPES = str.maketrans({
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "±": r"$\pm$", "–": "--", "−": "$-$", "†": r"$^\dagger$", "✓": r"$\checkmark$",
    "✗": r"$\times$", "×": r"$\times$", "·": r"$\cdot$",
})


def _escape(text: str) -> str:
    return text.translate(_ESCAPES)


LATEX = Markup(escape=_escape, bold=lambda s: rf"\textbf{{{s}}}", pm=r"$\pm$", minus="$-$",
               dagger=r"$^\dagger$", holds=r"$\checkmark$", fails=r"$\times$", dash="--")

_PREAMBLE = r"""\documentclass[10pt]{article}
\usepackage[a4paper,landscape,margin=1.5cm]{geometry}
\usepackage[T1]{fontenc}
\usepackage[utf8]{inputenc}
\usepackage{booktabs}
\usepackage{graphicx}
\usepackage{amssymb}
\setlength{\parindent}{0pt}
\begin{document}
"""


def _header(table: Table) -> list[str]:
    lines = []
    last = len(table.header) - 1
    for level, spans in enumerate(table.header):
        cells, rules, col = [_escape(table.stub) if level == last else ""], [], 2
        for span in spans:
            text = _escape(span.text)
            cells.append(text if span.width == 1
                         else rf"\multicolumn{{{span.width}}}{{c}}{{{text}}}")
            if span.rule:
                rules.append(rf"\cmidrule(lr){{{col}-{col + span.width - 1}}}")
            col += span.width
        lines.append(" & ".join(cells) + r" \\")
        if rules:
            lines.append("".join(rules))
    return lines


def _table(table: Table) -> str:
    body = [" & ".join([_escape(r.label), *(format_cell(c, LATEX) for c in r.cells)]) + r" \\"
            for r in table.rows]
    # The resizebox shrinks a table only when it is wider than the line (Table IV's ten
    # "0.020 ± 0.001" columns are); narrower tables keep their natural size.
    lines = [r"\begin{center}", rf"\textbf{{{_escape(table.title)}}}\par\smallskip", r"\small",
             r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%",
             rf"\begin{{tabular}}{{l{'c' * len(table.columns)}}}", r"\toprule", *_header(table),
             r"\midrule", *body, r"\bottomrule", r"\end{tabular}}\par\smallskip",
             rf"\begin{{minipage}}{{0.9\linewidth}}\footnotesize {_escape(table.caption)}"
             r"\end{minipage}", r"\end{center}"]
    return "\n".join(lines)


def _block(block: Heading | Paragraph | Bullets | Table | Figure) -> str:
    match block:
        case Heading(text=text, level=1):
            return rf"{{\LARGE\bfseries {_escape(text)}\par}}\bigskip"
        case Heading(text=text, level=level):
            return rf"\{'sub' * (level - 2)}section*{{{_escape(text)}}}"
        case Paragraph(text=text):
            return _escape(text) + "\n"
        case Bullets(items=items):
            return "\n".join([r"\begin{itemize}", *(rf"\item {_escape(i)}" for i in items),
                              r"\end{itemize}"])
        case Table():
            return _table(block)
        case Figure(caption=caption, filename=filename):
            return "\n".join([r"\begin{center}", r"\includegraphics[width=\linewidth,"
                              rf"height=0.8\textheight,keepaspectratio]{{{filename}}}\par",
                              rf"\footnotesize {_escape(caption)}", r"\end{center}"])
    raise TypeError(f"unknown block {block!r}")


def render_latex(report: Report) -> str:
    """The report as a standalone LaTeX document (the figure is included from its file)."""
    return _PREAMBLE + "\n\n".join(_block(b) for b in report.blocks) + "\n\\end{document}\n"
