"""Benchmark reports: the paper's Tables I to V from an evaluation results folder.

``render_report(results, out)`` writes ``report.md``, ``report.tex`` (standalone LaTeX,
booktabs) and ``report.html`` (self-contained, with its plots), each atomically.
It reads the results folder only (contract: ``docs/architecture.md``, "Evaluation results
contract"); see ``docs/reports.md`` for how cells are aggregated and shown.
"""

from __future__ import annotations

from .compare import FINDINGS, Comparison, Side, comparisons, paper_comparisons
from .document import build_report
from .model import Report
from .report import FORMATS, render_report
from .results import Results, Stat, load_results

__all__ = [
    "FINDINGS",
    "FORMATS",
    "Comparison",
    "Report",
    "Results",
    "Side",
    "Stat",
    "build_report",
    "comparisons",
    "load_results",
    "paper_comparisons",
    "render_report",
]
