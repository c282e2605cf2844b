"""The paper-numbers module against the paper's LaTeX source.

Rows copied verbatim from the paper are always checked; when the paper itself is reachable
(``../shared/seed/`` beside the checkout) every row of Tables I to V is checked too.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from reports.paper import PAPER_DATASET, PAPER_METRICS, PAPER_TIMING_MS, paper_value
from store.schema import CONDITIONS

PAPER = Path(__file__).resolve().parents[2] / "shared" / "seed" / "000_4580e812afb1d17c.txt"

# Verbatim from the paper's source (Tables I, II, III, IV and V).
VERBATIM = {
    ("dataset", "seen"): r"Seen   & 1500/32274 & 1200/25751 & 300/6523 & 272/4476    & "
                         r"131/1810       & 28/2047    \\",
    ("chamfer_mm", "unic"): r"\unic{}              & \multicolumn{1}{c|}{9.6}                  & "
                            r"\textbf{9.4}            & \textbf{9.7}             & "
                            r"\textbf{9.7}             & \textbf{9.8}     & "
                            r"\multicolumn{1}{c|}{\textbf{33.4}}           & 32.5 & "
                            r"\textbf{33.5} & {33.5} & \textbf{32.9} \\",
    ("point_mm", "unic_nomask"): r"\unic{} w/o Masked Fusion  & \multicolumn{1}{c|}{\textbf{14.8}}"
                                 r"         & 18.8                    & 118.4                    "
                                 r"& 18.2                    & 128.0     & "
                                 r"\multicolumn{1}{c|}{26.4}                & 27.8 & 125.7 & "
                                 r"28.6 & 132.4     \\",
    ("noncontact_mae", "visual"): r"Visual Estimation    & \multicolumn{1}{c|}{0.054}          "
                                  r"        & 0.054                   & -                    & -"
                                  r"                  & -      & \multicolumn{1}{c|}{{0.051}}  "
                                  r"     & 0.048 & - & - & -\\\hline",
    ("timing", "unic"): r"0.0015~s & 0.0015~s & 0.0011~s & 0.0015~s & 0.0010~s \\",
}

_ROW_LABELS = {r"\unic{}": "unic", r"\unic{} w/o Masked Fusion": "unic_nomask",
               "E2E Regression": "e2e", "Visual Estimation": "visual"}
_TABLE_LABELS = {"chamfer_mm": "tab:contact_patch", "point_mm": "tab:single_contact",
                 "noncontact_mae": "tab:non_contact"}


def _cells(row: str) -> list[str]:
    """Cells of a LaTeX tabular row, markup removed (multicolumn, textbf, braces, rules)."""
    row = row.replace(r"\hline", "").strip().removesuffix(r"\\").strip()
    row = re.sub(r"\\multicolumn\{\d+\}\{[^}]*\}", "", row)
    row = re.sub(r"\\textbf", "", row)
    cells = [c.strip() for c in row.split("&")]
    return [c.replace("{", "").replace("}", "").strip() for c in cells]


def _number(text: str) -> float | None:
    text = text.removesuffix("~s")
    return None if text == "-" else float(text)


def _check_metric_row(metric: str, method: str, row: str) -> None:
    cells = _cells(row)
    values = [_number(c) for c in cells[1:]]
    n = len(CONDITIONS)
    assert tuple(values[:n]) == PAPER_METRICS[metric][method]["seen"]
    assert tuple(values[n:]) == PAPER_METRICS[metric][method]["unseen"]


def test_verbatim_rows_match() -> None:
    seen = _cells(VERBATIM[("dataset", "seen")])[1:]
    assert [tuple(map(int, c.split("/"))) for c in seen] == list(PAPER_DATASET["seen"].values())
    for key in (("chamfer_mm", "unic"), ("point_mm", "unic_nomask"),
                ("noncontact_mae", "visual")):
        _check_metric_row(*key, VERBATIM[key])
    timing = tuple(round(_number(c) * 1000, 6) for c in _cells(VERBATIM[("timing", "unic")]))
    assert timing == PAPER_TIMING_MS["unic"]


def test_spot_values() -> None:
    assert paper_value("chamfer_mm", "unic", "seen", "all") == 9.6
    assert paper_value("chamfer_mm", "unic", "unseen", "all") == 33.4
    assert paper_value("point_mm", "unic", "unseen", "all") == 23.4
    assert paper_value("noncontact_mae", "unic", "seen", "all") == 0.024
    assert paper_value("chamfer_mm", "visual", "seen", "no_tactile") is None
    assert paper_value("noncontact_mae", "e2e", "seen", "all") is None  # omitted by the paper


def _table_rows(text: str, label: str) -> dict[str, str]:
    start = text.index(rf"\label{{{label}}}")
    block = text[start:text.index(r"\end{tabular}", start)]
    rows = {}
    for line in block.splitlines():
        head = line.split("&")[0].strip()
        if head in _ROW_LABELS:
            rows[_ROW_LABELS[head]] = line
    return rows


@pytest.mark.skipif(not PAPER.is_file(), reason="paper source not beside the checkout")
def test_every_cell_matches_the_paper() -> None:
    text = PAPER.read_text()
    for metric, label in _TABLE_LABELS.items():
        rows = _table_rows(text, label)
        assert set(rows) == set(PAPER_METRICS[metric])
        for method, row in rows.items():
            _check_metric_row(metric, method, row)
    dataset = text[text.index(r"\label{tab:dataset}"):]
    for objects, name in (("seen", "Seen"), ("unseen", "Unseen")):
        line = next(ln for ln in dataset.splitlines() if ln.strip().startswith(name))
        counts = [tuple(map(int, c.split("/"))) for c in _cells(line)[1:]]
        assert counts == list(PAPER_DATASET[objects].values())
    timing = text[text.index("Average inference time"):text.index(r"\label{tab:inference_time}")]
    line = next(ln for ln in timing.splitlines() if "~s" in ln)
    assert tuple(round(_number(c) * 1000, 6) for c in _cells(line)) == PAPER_TIMING_MS["unic"]
