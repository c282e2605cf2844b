"""Build the report's tables (the paper's I to V, ours and theirs, plus comparisons).

Each builder returns a :class:`~reports.model.Table`; nothing here knows an output format.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import polars as pl

from store.schema import CONDITIONS, METRICS, TABLE_ONE_GROUPS, MetricSpec, metric

from .compare import Comparison
from .labels import (
    METHODS,
    OBJECT_LABELS,
    OBJECTS,
    condition_heading,
    condition_label,
    method_label,
    not_applicable,
)
from .model import Cell, Row, Span, Table, mark_best
from .paper import (
    PAPER_DATASET,
    PAPER_METRICS,
    PAPER_SOURCE,
    PAPER_TIMING_DEVICE,
    PAPER_TIMING_MS,
    paper_value,
)
from .results import Results, Stat

__all__ = [
    "comparison_table",
    "curves_table",
    "dataset_table",
    "metric_table",
    "paper_dataset_table",
    "paper_metric_table",
    "paper_timing_table",
    "signal_table",
    "timing_table",
]

_GROUP_LABELS = {"all": "All", "train": "Train", "valid": "Valid",
                 "all_contact": "All contact", "single_contact": "Single contact",
                 "no_contact": "No contact"}
_CONDITIONS = tuple(c.name for c in CONDITIONS)
_COMPARED = tuple(m for m in METRICS if m.accuracy)
_LEGEND = ("Lower is better; bold: best per column; n/a: no data (listed under cells without "
           "data); –: does not apply, as in the paper.")
_PAPER_NOTE = (f"The paper's numbers, for reference ({PAPER_SOURCE}). Bold marks the best per "
               "column by our rule; the paper's own bold differs.")
_PAPER_REF = f"The paper's numbers, for reference ({PAPER_SOURCE})."


def _grid_header() -> tuple[tuple[tuple[Span, ...], ...], tuple[str, ...]]:
    """The paper's Tables II to IV header: objects / (All | removals) / condition."""
    n = len(_CONDITIONS)
    groups = tuple(Span(OBJECT_LABELS[o], n, rule=True) for o in OBJECTS)
    removal = (Span(""), Span("Test-time modality removal", n - 1, rule=True)) * len(OBJECTS)
    leaves = tuple(Span(condition_label(c)) for c in _CONDITIONS) * len(OBJECTS)
    flat = tuple(f"{o.capitalize()}: {condition_heading(c)}" for o in OBJECTS for c in _CONDITIONS)
    return (groups, removal, leaves), flat


def _seeds_text(results: Results) -> str:
    p = results.protocol
    seeds = ", ".join(str(s) for s in results.seeds)
    return (f"Ours: mean ± std over {len(results.seeds)} seeds ({seeds}) of each run's mean "
            f"over its last {p['last_k']} validations (every {p['val_every']} of "
            f"{p['epochs']} epochs).")


def _stat_cell(stat: Stat | None, spec_digits: int, scale: float, seeds: int) -> Cell:
    if stat is None:
        return Cell.missing()
    std = None if stat.std is None else stat.std * scale
    return Cell.value(stat.mean * scale, std, spec_digits, partial=stat.n < seeds)


def _notes(key: str, rows: Sequence[tuple[str, Sequence[Cell]]],
           columns: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Descriptions of the n/a cells and of the cells from fewer seeds."""
    missing, partial = [], []
    for label, cells in rows:
        for col, cell in zip(columns, cells, strict=True):
            where = f"Table {key}: {label}, {col}"
            if cell.kind == "missing":
                missing.append(where)
            elif cell.partial:
                partial.append(where)
    return tuple(missing), tuple(partial)


def metric_table(results: Results, spec: MetricSpec) -> Table:
    """Tables II to IV (and the miss-rate table): methods x (objects x condition)."""
    header, flat = _grid_header()
    methods = [m for m in results.methods if not _row_omitted(m, spec.name)]
    rows = []
    for method in methods:
        cells = []
        for objects in OBJECTS:
            for cond in _CONDITIONS:
                if not_applicable(method, cond, spec.name):
                    cells.append(Cell.not_applicable())
                    continue
                stat = results.cell(method, objects, spec.subset, cond, spec.name)
                cells.append(_stat_cell(stat, spec.digits, spec.scale, len(results.seeds)))
        rows.append((method_label(method), cells))
    missing, partial = _notes(spec.table, rows, flat)
    caption = f"{_seeds_text(results)} {_LEGEND}"
    if partial:
        caption += " †: from fewer seeds than the protocol (listed at the end)."
    return Table(key=spec.table, title=f"Table {spec.table}: {spec.title}", caption=caption,
                 stub="Method", header=header, columns=flat,
                 rows=mark_best(tuple(Row(lbl, tuple(c)) for lbl, c in rows)),
                 missing=missing, partial=partial)


def _row_omitted(method: str, metric: str) -> bool:
    # A row whose every cell is undefined by design is left out, as the paper leaves E2E out
    # of Table IV.
    return all(not_applicable(method, c, metric) for c in _CONDITIONS)


def paper_metric_table(spec: MetricSpec) -> Table | None:
    """The paper's version of a metric table; ``None`` for metrics the paper lacks."""
    if spec.name not in PAPER_METRICS:
        return None
    header, flat = _grid_header()
    rows = []
    for method in (m for m in METHODS if m in PAPER_METRICS[spec.name]):
        cells = []
        for objects in OBJECTS:
            for cond in _CONDITIONS:
                value = paper_value(spec.name, method, objects, cond)
                cells.append(Cell.not_applicable() if value is None
                             else Cell.value(value, None, spec.digits))
        rows.append(Row(method_label(method), tuple(cells)))
    return Table(key=f"{spec.table}-paper", title=f"Table {spec.table} (paper): {spec.title}",
                 caption=_PAPER_NOTE, stub="Method", header=header, columns=flat,
                 rows=mark_best(tuple(rows)), reference=True)


def _count_table(key: str, title: str, caption: str,
                 count: Callable[[str, str], tuple[int, int] | None],
                 reference: bool = False) -> Table:
    labels = tuple(_GROUP_LABELS[g] for g in TABLE_ONE_GROUPS)
    rows = []
    for objects in OBJECTS:
        cells = []
        for group in TABLE_ONE_GROUPS:
            value = count(objects, group)
            cells.append(Cell.missing() if value is None
                         else Cell.literal(f"{value[0]}/{value[1]}"))
        rows.append((objects.capitalize(), cells))
    missing, _ = _notes(key, rows, labels)
    return Table(key=key, title=title, caption=caption, stub="Objects",
                 header=(tuple(Span(t) for t in labels),), columns=labels,
                 rows=tuple(Row(lbl, tuple(c)) for lbl, c in rows), missing=missing,
                 reference=reference)


def dataset_table(results: Results) -> Table:
    """Table I: episodes/frames per object set and group, from ``dataset.parquet``."""
    store = results.evaluation["store"]
    return _count_table(
        "I", "Table I: number of episodes/frames in each set",
        f"Episodes/frames per object set and group, as counted in store {store['path']} "
        f"version {store['version']}.", results.count)


def paper_dataset_table() -> Table:
    """The paper's Table I."""
    def count(objects: str, group: str) -> tuple[int, int] | None:
        return PAPER_DATASET[objects].get(group)

    return _count_table("I-paper", "Table I (paper): number of episodes/frames in each set",
                        _PAPER_REF, count, reference=True)


def _timing_rows(results: Results) -> list[tuple[str, str, int]]:
    """(method, device, threads) groups in row order."""
    groups = {(str(m), str(d), int(t)) for m, d, t in
              results.timing.select("method", "device", "threads").unique().iter_rows()}
    order = {m: i for i, m in enumerate(results.methods)}
    return sorted(groups, key=lambda g: (order.get(g[0], len(order)), g[0], g[1], g[2]))


def _threads(counts: list[int]) -> str:
    """'1 thread', '2 threads', '1, 2 threads'."""
    return ", ".join(str(n) for n in counts) + (" thread" if counts == [1] else " threads")


def _timing_caption(results: Results) -> str:
    t = results.timing

    def distinct(col: str) -> list:
        return sorted(set(t[col].to_list()))

    def values(col: str) -> str:
        return ", ".join(str(v) for v in distinct(col))

    if t.is_empty():
        return "No timing data."
    return (f"Mean ± std over {values('passes')} forward passes with {values('points')} "
            f"points, in ms, on {values('device')} ({_threads(distinct('threads'))}). {_LEGEND}")


def timing_table(results: Results) -> Table:
    """Table V: inference time (ms) per condition, one row per method and device."""
    labels = tuple(condition_heading(c, capital=True) for c in _CONDITIONS)
    groups = _timing_rows(results)
    several = len({(d, t) for _, d, t in groups}) > 1
    index = {(r["method"], r["device"], r["threads"], r["condition"]): r
             for r in results.timing.iter_rows(named=True)}
    rows = []
    for method, device, threads in groups:
        cells = []
        for cond in _CONDITIONS:
            row = index.get((method, device, threads, cond))
            if not_applicable(method, cond):
                cells.append(Cell.not_applicable())
            elif row is None or row["mean_ms"] is None or row["mean_ms"] != row["mean_ms"]:
                cells.append(Cell.missing())
            else:
                std = row["std_ms"] if row["std_ms"] == row["std_ms"] else None
                cells.append(Cell.value(row["mean_ms"], std, 2))
        label = method_label(method) + (f" ({device}, {_threads([threads])})" if several else "")
        rows.append((label, cells))
    missing, _ = _notes("V", rows, labels)
    if not rows:
        missing = ("Table V: timing.parquet has no rows",)
    return Table(key="V", title="Table V: inference time (ms) per test-time condition",
                 caption=_timing_caption(results), stub="Method",
                 header=(tuple(Span(t) for t in labels),), columns=labels,
                 rows=mark_best(tuple(Row(lbl, tuple(c)) for lbl, c in rows)),
                 missing=missing)


def paper_timing_table() -> Table:
    """The paper's Table V (UNIC only, RTX 3080; printed in seconds, shown in ms)."""
    labels = tuple(condition_heading(c, capital=True) for c in _CONDITIONS)
    rows = tuple(Row(f"{method_label(m)} ({PAPER_TIMING_DEVICE})",
                     tuple(Cell.not_applicable() if v is None else Cell.value(v, None, 1)
                           for v in values))
                 for m, values in PAPER_TIMING_MS.items())
    return Table(key="V-paper", title="Table V (paper): inference time (ms), 100 passes, "
                 "1,024 points", caption=_PAPER_REF, stub="Method",
                 header=(tuple(Span(t) for t in labels),), columns=labels, rows=rows,
                 reference=True)


def comparison_table(items: Sequence[Comparison], key: str, title: str, caption: str,
                     reference: bool = False) -> Table:
    """Comparisons: one row per (finding, sides), one column per metric and object set.

    A cell is worse - better in the metric's display unit with a mark saying whether the
    finding holds; blank where the finding does not cover the metric; n/a without data (the
    underlying cells are already listed by their own tables).
    """
    specs = _COMPARED
    header = (tuple(Span(s.short, len(OBJECTS), rule=True) for s in specs),
              tuple(Span(o.capitalize()) for _ in specs for o in OBJECTS))
    flat = tuple(f"{s.short}: {o}" for s in specs for o in OBJECTS)
    grouped: dict[tuple[str, str, str], dict[tuple[str, str], Comparison]] = {}
    for c in items:
        grouped.setdefault((c.finding, c.better.label, c.worse.label), {})[
            (c.metric, c.objects)] = c
    rows = []
    for (_, better, worse), by_cell in grouped.items():
        cells = []
        for spec in specs:
            for objects in OBJECTS:
                found = by_cell.get((spec.name, objects))
                if found is None:
                    cells.append(Cell.literal(""))
                elif found.delta is None:
                    cells.append(Cell.missing())
                else:
                    cells.append(Cell.delta(found.delta * spec.scale, spec.digits))
        rows.append(Row(f"{better} < {worse}", tuple(cells)))
    return Table(key=key, title=title, caption=caption, stub="Expected: better < worse",
                 header=header, columns=flat, rows=tuple(rows), reference=reference)


def curves_table(results: Results) -> Table:
    """The learning curves as numbers: per method and split (validation; the training
    sample), the all-contact Chamfer distance (mm, seen objects, mean over seeds) at every
    validation epoch."""
    assert results.curves is not None
    spec = metric("chamfer_mm")
    part = results.curves.filter((pl.col("metric") == spec.name) & (pl.col("objects") == "seen")
                                 & pl.col("value").is_not_nan())
    epochs = tuple(sorted(set(part["epoch"].to_list())))
    labels = tuple(f"epoch {e}" for e in epochs)
    rows = []
    for method in results.methods:
        for split, name in (("train", "train"), ("val", "validation")):
            mine = part.filter((pl.col("method") == method) & (pl.col("split") == split))
            if mine.is_empty():
                continue
            means = dict(mine.group_by("epoch").agg(pl.col("value").mean()).iter_rows())
            rows.append(Row(f"{method_label(method)} ({name})", tuple(
                Cell.missing() if e not in means else Cell.value(means[e], None, spec.digits)
                for e in epochs)))
    return Table(key="curves", title="Learning curves: Chamfer distance (mm), seen objects, "
                 "all modalities, per validation",
                 caption="Mean over seeds of each validation's value on the validation split "
                 "and on a fixed sample of the training frames. A model that over-fits its "
                 "training episodes improves on the train rows while its validation rows rise.",
                 stub="Method (split)", header=(tuple(Span(t) for t in labels),),
                 columns=labels, rows=tuple(rows))


def signal_table(results: Results) -> Table:
    """``bench.signal_information``: held-out error of the contact point per input subset."""
    assert results.signal is not None
    info = results.signal
    labels = ("Train (mm)", "Held-out seen (mm)", "Held-out unseen (mm)")
    rows = tuple(Row(f"{r['target']}: {' + '.join(r['inputs'])}", tuple(
        Cell.missing() if r[k] is None or r[k] != r[k] else Cell.value(r[k], None, 1)
        for k in ("train_mm", "seen_mm", "unseen_mm"))) for r in info["rows"])
    share = ", ".join(f"{k} {'n/a' if v is None else f'{v:.2f}'}"
                      for k, v in info.get("between_episode_share", {}).items())
    dropout = (f", each modality of a multi-modality subset dropped with probability "
               f"{info['dropout']:g} in training" if info.get("dropout") else "")
    return Table(key="signal", title="Contact-location information per modality "
                 "(bench.signal_information)",
                 caption=f"A small network regresses the contact point from each input subset, "
                 f"trained on the train split of store {info['store']} version "
                 f"{info['version']} (the evaluation's), scored on held-out episodes "
                 f"({info.get('target_frame', '?')} frame, {info.get('epochs', '?')} epochs, "
                 f"seed {info.get('seed', '?')}{dropout}). Share of each modality's variance "
                 f"between episodes: {share}.", stub="Target: inputs",
                 header=(tuple(Span(t) for t in labels),), columns=labels, rows=rows)
