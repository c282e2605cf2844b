"""The rendered report: tables and their layout, bold, n/a cells, and the three formats."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import polars as pl
import pytest

from evaluate.runner import summarise
from reports import build_report, comparisons, load_results, paper_comparisons, render_report
from reports.labels import OBJECTS, condition_label, not_applicable
from reports.model import Table
from reports.render_html import render_html
from reports.render_md import render_markdown
from reports.render_tex import render_latex
from store.errors import ConfigError, DataError
from store.schema import CONDITIONS, METRICS
from tests.report_sample import write_sample_results, write_sample_signal

N_COLS = len(OBJECTS) * len(CONDITIONS)
# Cells dropped from the fixture folder: they must show as n/a and be listed.
DROPPED = [("e2e", "unseen", "no_wrench_tactile", "chamfer_mm"),
           ("unic", "seen", "no_rotation", "point_mm")]


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = write_sample_results(tmp_path_factory.mktemp("results"))
    metrics = pl.read_parquet(out / "metrics.parquet")
    for method, objects, cond, metric in DROPPED:
        metrics = metrics.filter(~((pl.col("method") == method) & (pl.col("objects") == objects)
                                   & (pl.col("condition") == cond)
                                   & (pl.col("metric") == metric)))
    # One seed without a value: that cell averages 2 of 3 seeds and is marked.
    metrics = metrics.with_columns(
        pl.when((pl.col("method") == "unic_nomask") & (pl.col("seed") == 2)
                & (pl.col("condition") == "all") & (pl.col("metric") == "noncontact_mae")
                & (pl.col("objects") == "seen"))
        .then(float("nan")).otherwise(pl.col("value")).alias("value"))
    metrics.write_parquet(out / "metrics.parquet")
    summarise(metrics).write_parquet(out / "summary.parquet")
    return out


@pytest.fixture(scope="module")
def rendered(folder: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("report")
    paths = render_report(folder, out)
    return {p.suffix.lstrip("."): p for p in paths}


@pytest.fixture(scope="module")
def tables(folder: Path) -> dict[str, Table]:
    return {t.key: t for t in build_report(load_results(folder), figure=False).tables}


def test_every_table_is_there(tables: dict[str, Table]) -> None:
    expected = {"I", "I-paper", "II", "II-paper", "II-b", "III", "III-paper", "IV",
                "IV-paper", "V", "V-paper", "C", "C-paper"}
    assert set(tables) == expected
    assert [r.label for r in tables["I"].rows] == ["Seen", "Unseen"]
    assert tables["I"].columns == ("All", "Train", "Valid", "All contact", "Single contact",
                                   "No contact")


@pytest.mark.parametrize("key", ["II", "III", "IV", "II-b"])
def test_metric_table_layout(tables: dict[str, Table], key: str) -> None:
    table = tables[key]
    labels = ["UNIC", "UNIC w/o Masked Fusion", "E2E Regression", "Visual Estimation"]
    if key in ("IV", "II-b"):
        # as the paper: E2E has no no-contact MAE; its L points are never an empty patch
        labels.remove("E2E Regression")
    assert [r.label for r in table.rows] == labels
    assert len(table.columns) == N_COLS
    assert [s.text for s in table.header[0]] == ["Seen objects", "Unseen objects"]
    assert [s.text for s in table.header[-1]] == [c.label for c in CONDITIONS] * len(OBJECTS)
    visual = next(r for r in table.rows if r.label == "Visual Estimation")
    kinds = [c.kind for c in visual.cells]
    assert kinds == ["value", "value", "na", "na", "na"] * len(OBJECTS)


def test_bold_marks_the_true_best(folder: Path, tables: dict[str, Table]) -> None:
    summary = pl.read_parquet(folder / "summary.parquet")
    for spec in METRICS:
        table = tables[spec.table]
        for j, (objects, cond) in enumerate((o, c.name) for o in OBJECTS for c in CONDITIONS):
            rows = summary.filter((pl.col("objects") == objects) & (pl.col("condition") == cond)
                                  & (pl.col("metric") == spec.name)
                                  & (pl.col("subset") == spec.subset))
            means = {m: round(v * spec.scale, spec.digits)
                     for m, v in zip(rows["method"], rows["mean"], strict=True)
                     if v == v and not not_applicable(m, cond, spec.name)}
            best = min(means.values())
            expected = {m for m, v in means.items() if v == best}
            labels = {"unic": "UNIC", "unic_nomask": "UNIC w/o Masked Fusion",
                      "e2e": "E2E Regression", "visual": "Visual Estimation"}
            bold = {r.label for r in table.rows if r.cells[j].bold}
            assert bold == {labels[m] for m in expected}, (spec.name, objects, cond)


def test_bold_ties_and_lonely_columns() -> None:
    from reports.model import Cell, Row, mark_best

    rows = mark_best((Row("a", (Cell.value(1.04, None, 1), Cell.value(5.0, None, 1))),
                      Row("b", (Cell.value(0.96, None, 1), Cell.missing())),
                      Row("c", (Cell.value(2.0, None, 1), Cell.not_applicable()))))
    assert [r.cells[0].bold for r in rows] == [True, True, False]  # 1.0 and 1.0 as shown
    assert not rows[0].cells[1].bold  # nothing to compare against


def test_missing_cells_are_na_and_listed(tables: dict[str, Table],
                                         rendered: dict[str, Path]) -> None:
    chamfer = tables["II"]
    e2e = next(r for r in chamfer.rows if r.label == "E2E Regression")
    assert e2e.cells[-1].kind == "missing"
    assert chamfer.missing == ("Table II: E2E Regression, Unseen: no FT & Tac",)
    assert tables["III"].missing == ("Table III: UNIC, Seen: no Rotation",)
    md = rendered["md"].read_text()
    notes = md[md.index("## Cells without data"):]
    assert "- Table II: E2E Regression, Unseen: no FT & Tac" in notes
    assert "- Table III: UNIC, Seen: no Rotation" in notes
    assert "n/a" in md
    for fmt in ("tex", "html"):
        assert "Table III: UNIC, Seen: no Rotation" in rendered[fmt].read_text()


def test_partial_cells_are_marked(tables: dict[str, Table], rendered: dict[str, Path]) -> None:
    table = tables["IV"]
    cell = next(r for r in table.rows if r.label == "UNIC w/o Masked Fusion").cells[0]
    assert cell.partial and cell.kind == "value"
    assert table.partial == ("Table IV: UNIC w/o Masked Fusion, Seen: All",)
    assert "fewer than the protocol's 3 seeds" in rendered["md"].read_text()


def test_paper_tables_hold_the_paper_numbers(tables: dict[str, Table]) -> None:
    unic = tables["II-paper"].rows[0]
    assert unic.label == "UNIC" and unic.cells[0].mean == 9.6
    assert tables["II-paper"].reference and not tables["II"].reference
    assert [c.mean for c in tables["V-paper"].rows[0].cells] == [1.5, 1.5, 1.1, 1.5, 1.0]
    assert "RTX 3080" in tables["II-paper"].caption
    assert "real-robot" in tables["II-paper"].caption


def test_timing_table(tables: dict[str, Table]) -> None:
    timing = tables["V"]
    assert timing.columns == ("All", *(f"No {condition_label(c.name)}" for c in CONDITIONS[1:]))
    assert "cpu" in timing.caption and "100 forward passes" in timing.caption
    assert "(2 threads)" in timing.caption
    assert timing.rows[0].cells[0].bold  # UNIC is the fastest in the sample


def test_markdown(rendered: dict[str, Path]) -> None:
    md = rendered["md"].read_text()
    for title in ("Table I:", "Table II:", "Table II-b:", "Table III:", "Table IV:",
                  "Table V:", "Table II (paper)", "## Comparisons", "## Provenance"):
        assert title in md
    header = next(ln for ln in md.splitlines() if ln.startswith("| Method | Seen: All"))
    assert header.count("|") == N_COLS + 2
    assert "![" in md and "(degradation.png)" in md
    assert "**" in md and "±" in md


def _tabulars(tex: str) -> list[str]:
    return re.findall(r"\\begin\{tabular\}\{(.*?)\}\n(.*?)\\end\{tabular\}", tex, re.S)


def test_latex_booktabs_and_balance(rendered: dict[str, Path]) -> None:
    tex = rendered["tex"].read_text()
    assert tex.startswith(r"\documentclass") and tex.rstrip().endswith(r"\end{document}")
    unescaped = re.sub(r"\\[{}]", "", tex)
    assert unescaped.count("{") == unescaped.count("}")
    assert tex.count(r"\begin{") == tex.count(r"\end{")
    tabulars = _tabulars(tex)
    assert len(tabulars) == 13
    for spec, body in tabulars:
        assert body.lstrip().startswith(r"\toprule")
        assert r"\midrule" in body and body.rstrip().endswith(r"\bottomrule")
        width = len(spec)
        for line in body.splitlines():
            if not line.endswith(r"\\"):
                continue
            cells = re.split(r"(?<!\\)&", line)
            spans = sum(int(m) - 1 for m in re.findall(r"\\multicolumn\{(\d+)\}", line))
            assert len(cells) + spans == width, line
    assert r"FT \& Tac" in tex and r"\textbf{" in tex and r"$\pm$" in tex
    assert r"\includegraphics" in tex and "degradation.png" in tex


def test_html_is_self_contained(rendered: dict[str, Path]) -> None:
    page = rendered["html"].read_text()
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", page)
    assert refs and all(r.startswith("data:") for r in refs)
    assert "<link" not in page and "<script" not in page and "url(" not in page
    img = re.search(r'src="data:image/png;base64,([^"]+)"', page)
    assert img and base64.b64decode(img.group(1)).startswith(b"\x89PNG")
    assert page.count("<table>") == 13 and "<strong>" in page and "<style>" in page


def test_outputs_and_formats(folder: Path, rendered: dict[str, Path], tmp_path: Path) -> None:
    assert set(rendered) == {"md", "tex", "html", "png"}
    assert rendered["png"].read_bytes().startswith(b"\x89PNG")
    assert not [p for p in rendered["md"].parent.iterdir() if p.name.endswith(".part")]
    only_html = render_report(folder, tmp_path, formats=("html",))
    assert only_html == [tmp_path / "report.html"]  # the page embeds its figure
    with pytest.raises(ConfigError, match="pdf"):
        render_report(folder, tmp_path, formats=("pdf",))


def test_provenance_footer(rendered: dict[str, Path]) -> None:
    md = rendered["md"].read_text()
    footer = md[md.index("## Provenance"):]
    for fragment in ("20 epochs", "every 2 epochs", "last 3 validations", "seeds 0, 1, 2",
                     "data/store, version v000001", "commit", "Machine: synthetic",
                     "Timing device(s): cpu"):
        assert fragment in footer


def test_comparisons(folder: Path) -> None:
    summary = load_results(folder).summary
    items = comparisons(summary)
    first = next(c for c in items if c.finding == "multimodal_vs_visual"
                 and c.metric == "chamfer_mm" and c.objects == "seen")
    mean = {(m, cond): v for m, cond, v in summary.filter(
        (pl.col("metric") == "chamfer_mm") & (pl.col("objects") == "seen")
        & (pl.col("subset") == "all_contact")).select("method", "condition", "mean").iter_rows()}
    assert first.delta == pytest.approx(mean[("visual", "all")] - mean[("unic", "all")])
    assert first.holds is True
    dropped = next(c for c in items if c.finding == "sampling_vs_e2e"
                   and c.metric == "chamfer_mm" and c.objects == "unseen")
    assert dropped.worse_mean is not None  # e2e "all" is present; only FT & Tac was dropped
    paper = paper_comparisons()
    unmasked_rot = next(c for c in paper if c.finding == "masked_vs_unmasked"
                        and c.better.condition == "no_rotation" and c.objects == "unseen"
                        and c.metric == "chamfer_mm")
    assert (unmasked_rot.better_mean, unmasked_rot.worse_mean) == (32.5, 28.4)
    assert unmasked_rot.holds is False


def test_unknown_method_and_several_devices(tmp_path: Path) -> None:
    folder = write_sample_results(tmp_path / "r", methods=("unic", "my_model"), seeds=(0, 1))
    timing = pl.read_parquet(folder / "timing.parquet")
    one = pl.lit(1, dtype=timing["threads"].dtype).alias("threads")
    pl.concat([timing, timing.with_columns(pl.lit("cuda:0").alias("device"), one)]).write_parquet(
        folder / "timing.parquet")
    report = build_report(load_results(folder), figure=False)
    by_key = {t.key: t for t in report.tables}
    assert [r.label for r in by_key["II"].rows] == ["UNIC", "my_model"]
    assert {r.label for r in by_key["V"].rows} >= {"UNIC (cpu, 2 threads)",
                                                   "UNIC (cuda:0, 1 thread)"}
    assert "(1, 2 threads)" in by_key["V"].caption
    md = render_markdown(report)
    assert r"| my\_model |" in md  # Markdown-escaped raw name
    assert render_latex(report) and render_html(report)


def test_empty_timing_is_listed(tmp_path: Path) -> None:
    folder = write_sample_results(tmp_path / "r")
    pl.read_parquet(folder / "timing.parquet").clear().write_parquet(folder / "timing.parquet")
    report = build_report(load_results(folder), figure=False)
    timing = next(t for t in report.tables if t.key == "V")
    assert timing.rows == () and timing.missing == ("Table V: timing.parquet has no rows",)
    assert "timing.parquet has no rows" in render_markdown(report)


def test_rendering_is_deterministic(folder: Path, rendered: dict[str, Path],
                                    tmp_path: Path) -> None:
    again = {p.suffix.lstrip("."): p for p in render_report(folder, tmp_path)}
    for fmt, path in rendered.items():
        assert again[fmt].read_bytes() == path.read_bytes(), fmt


def test_learning_curves_and_signal_information_render_when_present(folder: Path,
                                                                    tmp_path: Path) -> None:
    import shutil

    rich = tmp_path / "results"
    shutil.copytree(folder, rich)
    rows = [{"method": m, "seed": s, "epoch": e, "split": split, "objects": "seen",
             "metric": "chamfer_mm", "value": 30.0 - e + (5.0 if split == "val" else 0.0)}
            for m in ("unic", "visual") for s in (0, 1, 2) for e in (2, 4)
            for split in ("train", "val")]
    pl.DataFrame(rows).write_parquet(rich / "curves.parquet")
    write_sample_signal(rich)
    report = build_report(load_results(rich), figure=True)
    by_key = {t.key: t for t in report.tables}
    curves = by_key["curves"]
    assert curves.columns == ("epoch 2", "epoch 4")
    assert [r.label for r in curves.rows][:2] == ["UNIC (train)", "UNIC (validation)"]
    assert [c.mean for c in curves.rows[1].cells] == [33.0, 31.0]  # mean over seeds
    assert by_key["signal"].rows[0].label == "contact point (gripper frame): wrench + tactile"
    assert "dropped with probability 0.25 in training" in by_key["signal"].caption
    assert "the train split of store data/store version v000001" in by_key["signal"].caption
    assert any(f.filename == "learning_curves.png" and f.png.startswith(b"\x89PNG")
               for f in report.figures)
    (rich / "signal_information.json").write_text("{}")
    with pytest.raises(DataError, match="expected an object with rows"):
        load_results(rich)


def test_a_signal_share_without_data_is_na(folder: Path, tmp_path: Path) -> None:
    import shutil

    rich = shutil.copytree(folder, tmp_path / "results")
    signal = write_sample_signal(rich)
    info = json.loads(signal.read_text())
    info["between_episode_share"] = {"wrench": None, "tactile": 0.25}
    signal.write_text(json.dumps(info))
    table = next(t for t in build_report(load_results(rich), figure=False).tables
                 if t.key == "signal")
    assert "wrench n/a, tactile 0.25" in table.caption


def test_out_that_is_a_file_is_one_line(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "taken"
    out.write_text("not a folder")
    with pytest.raises(DataError, match="taken") as info:
        render_report(folder, out, formats=("md",))
    assert "\n" not in str(info.value)


def test_a_renderer_fault_writes_nothing(folder: Path, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from reports import report as report_module

    (tmp_path / "report.md").write_text("old report")

    def broken(_: object) -> str:
        raise RuntimeError("renderer fault")

    monkeypatch.setitem(report_module.RENDERERS, "html", broken)
    with pytest.raises(RuntimeError, match="renderer fault"):
        render_report(folder, tmp_path, formats=("md", "html"))
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"]
    assert (tmp_path / "report.md").read_text() == "old report"
