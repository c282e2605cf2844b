"""``render_report``: results folder in, report files out (what ``unic report`` calls)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from store.atomic import atomic_file
from store.errors import ConfigError, DataError

from .document import build_report
from .model import Report
from .render_html import render_html
from .render_md import render_markdown
from .render_tex import render_latex
from .results import load_results

__all__ = ["FORMATS", "render_report"]

RENDERERS: dict[str, Callable[[Report], str]] = {
    "md": render_markdown, "tex": render_latex, "html": render_html}
FORMATS: tuple[str, ...] = tuple(RENDERERS)
"""Output formats: ``report.md``, ``report.tex``, ``report.html``."""


def render_report(results: str | Path, out: str | Path,
                  formats: Iterable[str] = FORMATS) -> list[Path]:
    """Render the benchmark report of the results folder ``results`` into ``out``.

    Writes ``report.<fmt>`` for each format, and every figure of the report beside them
    (``degradation.png``; ``learning_curves.png`` where the folder has curves) when Markdown
    or LaTeX is asked for (they link the figures; the HTML page embeds them). Every file is
    written atomically. Returns the written paths, figures last.

    Raises :class:`store.errors.DataError` for a results folder that cannot be reported
    (missing files, mixed runs) or an ``out`` that cannot be written (a file, no
    permission), and :class:`store.errors.ConfigError` for an unknown format.
    """
    formats = tuple(dict.fromkeys(formats))  # keep order, drop repeats
    unknown = [f for f in formats if f not in RENDERERS]
    if unknown or not formats:
        raise ConfigError(f"unknown report format {unknown[0]!r}; formats are "
                          f"{', '.join(FORMATS)}" if unknown else "no report format given")
    report = build_report(load_results(results))
    out = Path(out)
    # Every file is rendered before any is written: a renderer's fault leaves the folder as
    # it was, never a mix of old and new outputs.
    files: dict[Path, bytes] = {out / f"report.{fmt}": RENDERERS[fmt](report).encode()
                                for fmt in formats}
    if {"md", "tex"} & set(formats):
        files.update((out / figure.filename, figure.png) for figure in report.figures)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for path, data in files.items():
            with atomic_file(path) as tmp:
                tmp.write_bytes(data)
    except OSError as exc:
        raise DataError(f"cannot write the report to {out}: {exc.strerror or exc}") from exc
    return list(files)
