"""Read and check an evaluation results folder (the contract in ``docs/architecture.md``).

Everything the report shows comes from here, and nothing here looks at the store or the
models. A folder that cannot be reported as it is (a file missing, a column missing, runs that
do not belong together) raises one :class:`store.errors.DataError` naming what is wrong; cells
that simply have no data are not an error: the tables show them as "n/a".
"""

from __future__ import annotations

import json
import math
import reprlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from store.errors import DataError
from store.schema import (
    METRIC_NAMES,
    SOURCES,
    SPLITS,
    SUBSETS,
    TABLE_ONE_GROUPS,
    VALIDATION_SOURCE,
)

from .labels import CONDITION_NAMES, OBJECTS, method_order

__all__ = [
    "FILES",
    "Results",
    "Stat",
    "load_results",
]

# Column name -> kind, per file; kinds are checked loosely (any integer width, any float).
_STR, _INT, _NUM = "string", "integer", "number"
_COLUMNS: dict[str, dict[str, str]] = {
    "metrics.parquet": {"method": _STR, "seed": _INT, "objects": _STR, "subset": _STR,
                        "condition": _STR, "metric": _STR, "value": _NUM, "n_frames": _INT,
                        "source": _STR},
    "summary.parquet": {"method": _STR, "objects": _STR, "subset": _STR, "condition": _STR,
                        "metric": _STR, "mean": _NUM, "std": _NUM, "n_seeds": _INT},
    "timing.parquet": {"method": _STR, "condition": _STR, "device": _STR, "threads": _INT,
                       "points": _INT, "passes": _INT, "mean_ms": _NUM, "std_ms": _NUM},
    "dataset.parquet": {"objects": _STR, "group": _STR, "episodes": _INT, "frames": _INT},
    "curves.parquet": {"method": _STR, "seed": _INT, "epoch": _INT, "split": _STR,
                       "objects": _STR, "metric": _STR, "value": _NUM},
}
_KEYS: dict[str, tuple[str, ...]] = {
    "metrics.parquet": ("method", "seed", "objects", "subset", "condition", "metric", "source"),
    "summary.parquet": ("method", "objects", "subset", "condition", "metric"),
    "timing.parquet": ("method", "condition", "device", "threads"),
    "dataset.parquet": ("objects", "group"),
    "curves.parquet": ("method", "seed", "epoch", "split", "objects", "metric"),
}
_DOMAINS: dict[str, tuple[str, ...]] = {
    "objects": OBJECTS, "subset": SUBSETS, "condition": CONDITION_NAMES,
    "metric": METRIC_NAMES, "source": SOURCES, "group": TABLE_ONE_GROUPS,
    "split": SPLITS,
}
OPTIONAL: tuple[str, ...] = ("curves.parquet", "signal_information.json")
"""Files a results folder may hold: the learning curves (``unic evaluate`` writes them from
runs that logged them) and ``bench.signal_information``'s figures."""
FILES: tuple[str, ...] = (*(n for n in _COLUMNS if n not in OPTIONAL), "evaluation.json")
"""The files a results folder must hold."""

_CELL = ("method", "objects", "subset", "condition", "metric")


@dataclass(frozen=True)
class Stat:
    """One aggregated cell: mean and spread over ``n`` seeds (or timing passes)."""

    mean: float
    std: float | None
    n: int


@dataclass(frozen=True)
class Results:
    """A checked results folder: the four required tables, ``evaluation.json``, the run set,
    and the optional learning curves and signal information."""

    folder: Path
    metrics: pl.DataFrame
    summary: pl.DataFrame
    timing: pl.DataFrame
    dataset: pl.DataFrame
    evaluation: dict[str, Any]
    methods: tuple[str, ...]
    """Methods with validation metrics, in the paper's row order."""
    seeds: tuple[int, ...]
    """The seed set every method was run with."""

    cells: Mapping[tuple[str, ...], Stat] = field(repr=False, default_factory=dict)
    """Summary cells that have data, keyed by (method, objects, subset, condition, metric)."""
    curves: pl.DataFrame | None = None
    """Learning curves (``curves.parquet``), where the runs logged them."""
    signal: dict[str, Any] | None = None
    """``bench.signal_information``'s figures (``signal_information.json``), if present."""

    @property
    def protocol(self) -> dict[str, Any]:
        """``evaluation.json``'s protocol: epochs, val_every, last_k, seeds."""
        return self.evaluation["protocol"]

    def cell(self, method: str, objects: str, subset: str, condition: str,
             metric: str) -> Stat | None:
        """The summary cell, or ``None`` where there is no data (no row, no seeds, NaN)."""
        return self.cells.get((method, objects, subset, condition, metric))

    def count(self, objects: str, group: str) -> tuple[int, int] | None:
        """Table I: (episodes, frames) of a group, or ``None`` where the row is missing."""
        rows = self.dataset.filter((pl.col("objects") == objects) & (pl.col("group") == group))
        return None if rows.is_empty() else (int(rows["episodes"][0]), int(rows["frames"][0]))


def _summary_cells(summary: pl.DataFrame) -> dict[tuple[str, ...], Stat]:
    cells = {}
    for row in summary.iter_rows(named=True):
        mean, n = row["mean"], row["n_seeds"]
        if mean is None or math.isnan(mean) or not n:
            continue  # no data: the tables show n/a
        std = row["std"]
        std = None if std is None or math.isnan(std) else float(std)
        cells[tuple(row[c] for c in _CELL)] = Stat(float(mean), std, int(n))
    return cells


def load_results(folder: str | Path) -> Results:
    """Read ``folder`` and check it against the results contract.

    Raises :class:`DataError` (one line) for a missing file, column or key, a value outside
    the contract, duplicate rows, or mixed runs: methods with different seed sets, seeds other
    than the protocol's, runs from another protocol or store version, or a summary that does
    not match the metrics it claims to summarise.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"results folder {folder} does not exist")
    missing = [name for name in FILES if not (folder / name).is_file()]
    if missing:
        raise DataError(f"results folder {folder} is missing {', '.join(missing)}")
    frames = {name: _read_table(folder / name) for name in _COLUMNS
              if name not in OPTIONAL or (folder / name).is_file()}
    evaluation = _read_evaluation(folder / "evaluation.json")
    metrics = frames["metrics.parquet"].filter(pl.col("source") == VALIDATION_SOURCE)
    if metrics.is_empty():
        raise DataError(f"{folder / 'metrics.parquet'} has no rows with source = "
                        f"{VALIDATION_SOURCE}")
    seeds = _check_seed_sets(metrics, evaluation)
    _check_runs(metrics, evaluation)
    _check_summary(frames["summary.parquet"], metrics)
    return Results(folder=folder, metrics=frames["metrics.parquet"],
                   summary=frames["summary.parquet"], timing=frames["timing.parquet"],
                   dataset=frames["dataset.parquet"], evaluation=evaluation,
                   methods=tuple(method_order(metrics["method"].unique().to_list())),
                   seeds=seeds, cells=_summary_cells(frames["summary.parquet"]),
                   curves=frames.get("curves.parquet"),
                   signal=_read_signal(folder / "signal_information.json",
                                       evaluation["store"]))


def _read_signal(path: Path, store: Mapping[str, Any]) -> dict[str, Any] | None:
    """``bench.signal_information``'s JSON, checked for the fields the report shows and for
    being of the evaluation's ``store`` (``evaluation.json``'s)."""
    if not path.is_file():
        return None
    data = _read_json(path)
    if not isinstance(data.get("rows"), list):
        raise DataError(f"{path}: expected an object with rows (a list of objects of "
                        f"{', '.join(_SIGNAL_ROW)})")
    _check_fields(path, data, _SIGNAL_STORE)
    # Both files record the store as its resolved path (Store.path) and version number;
    # neither keeps the version's creation time, so these two are what can be compared.
    if (data["store"], data["version"]) != (store["path"], store["version"]):
        raise DataError(f"{path} is from store {data['store']} version {data['version']}, "
                        f"evaluation.json's is {store['path']} version {store['version']}")
    _check_fields(path, data, _SIGNAL, optional=True)
    for i, row in enumerate(data["rows"]):
        _check_fields(path, _typed(path, f"rows[{i}]", row, "an object"), _SIGNAL_ROW,
                      f"rows[{i}].")
    return data


def _read_table(path: Path) -> pl.DataFrame:
    try:
        df = pl.read_parquet(path)
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise DataError(f"{path} is not a readable Parquet file ({type(exc).__name__})") from exc
    columns = _COLUMNS[path.name]
    absent = [c for c in columns if c not in df.columns]
    if absent:
        raise DataError(f"{path} lacks column(s) {', '.join(absent)}")
    for name, kind in columns.items():
        if not _is_kind(df.schema[name], kind):
            raise DataError(f"{path}: column {name} is {df.schema[name]}, expected {kind}")
    # Categorical or Enum text compares and groups like plain strings from here on.
    df = df.with_columns(pl.col(c).cast(pl.String) for c, k in columns.items() if k == _STR)
    for name, allowed in _DOMAINS.items():
        if name in columns:
            _check_domain(path, df, name, allowed)
    keys = list(_KEYS[path.name])
    nulls = [k for k in keys if df[k].null_count()]
    if nulls:
        raise DataError(f"{path}: column {nulls[0]} has null values")
    dup = df.filter(df.select(keys).is_duplicated())
    if not dup.is_empty():
        raise DataError(f"{path} has duplicate rows for {_describe(dup.row(0, named=True), keys)}")
    return df


def _is_kind(dtype: pl.DataType, kind: str) -> bool:
    if kind == _STR:
        return dtype == pl.String or isinstance(dtype, pl.Categorical | pl.Enum)
    if kind == _INT:
        return dtype.is_integer()
    return dtype.is_numeric()


def _check_domain(path: Path, df: pl.DataFrame, column: str, allowed: Iterable[str]) -> None:
    allowed = tuple(allowed)
    bad = sorted(set(df[column].to_list()) - set(allowed), key=str)
    if bad:
        raise DataError(f"{path}: unknown {column} {bad[0]!r} (expected one of "
                        f"{', '.join(allowed)})")


def _describe(row: Mapping[str, Any], keys: Iterable[str]) -> str:
    return "/".join(str(row[k]) for k in keys)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path} is not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise DataError(f"{path} must hold a JSON object")
    return data


def _read_evaluation(path: Path) -> dict[str, Any]:
    data = _read_json(path)
    for key, kinds in (("protocol", _PROTOCOL), ("store", _STORE)):
        section = data.get(key)
        if not isinstance(section, dict):
            raise DataError(f"{path}: missing object {key!r}")
        _check_fields(path, section, kinds, f"{key}.")
    if not isinstance(data.get("runs"), list):
        raise DataError(f"{path}: missing list 'runs'")
    for i, run in enumerate(data["runs"]):
        _check_fields(path, _typed(path, f"runs[{i}]", run, "an object"), _RUN, f"runs[{i}].")
    if not isinstance(data.get("provenance"), dict):
        raise DataError(f"{path}: missing object 'provenance'")
    _check_fields(path, data["provenance"], _PROVENANCE, "provenance.", optional=True)
    return data


# The JSON files' fields the report reads, by kind (a name of _KINDS), so that a mistyped
# value is one line naming its file and key rather than a crash while rendering.
_PROTOCOL = {"epochs": "an integer", "val_every": "an integer", "last_k": "an integer",
             "seeds": "an integer or a list of integers"}
_STORE = {"path": "a string", "version": "an integer or a string"}
_RUN = {"method": "a string", "seed": "an integer"}
_PROVENANCE = {"tool": "a string", "tool_version": "a string", "git_commit": "a string or null",
               "machine": "a string", "python": "a string", "packages": "an object of strings"}
_SIGNAL_STORE = {"store": "a string", "version": "an integer or a string"}
_SIGNAL = {"epochs": "an integer", "seed": "an integer", "dropout": "a number",
           "target_frame": "a string", "between_episode_share": "an object of numbers or null"}
_SIGNAL_ROW = {"target": "a string", "inputs": "a list of strings", "train_mm": "a number or null",
               "seen_mm": "a number or null", "unseen_mm": "a number or null"}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)  # JSON true is no count


def _is_num(value: Any) -> bool:
    return _is_int(value) or isinstance(value, float)


_KINDS: dict[str, Callable[[Any], bool]] = {
    "an object": lambda v: isinstance(v, dict),
    "a string": lambda v: isinstance(v, str),
    "a string or null": lambda v: v is None or isinstance(v, str),
    "an integer": _is_int,
    "an integer or a string": lambda v: _is_int(v) or isinstance(v, str),
    "an integer or a list of integers":
        lambda v: _is_int(v) or (isinstance(v, list) and all(map(_is_int, v))),
    "a number": _is_num,
    "a number or null": lambda v: v is None or _is_num(v),
    "a list of strings": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
    "an object of strings":
        lambda v: isinstance(v, dict) and all(isinstance(x, str) for x in v.values()),
    "an object of numbers or null":
        lambda v: isinstance(v, dict) and all(x is None or _is_num(x) for x in v.values()),
}


def _typed(path: Path, key: str, value: Any, kind: str) -> Any:
    """``value`` if it is of ``kind`` (a name of :data:`_KINDS`), else a one-line error."""
    if not _KINDS[kind](value):
        raise DataError(f"{path}: {key} must be {kind}, not {reprlib.repr(value)}")
    return value


def _check_fields(path: Path, data: Mapping[str, Any], kinds: Mapping[str, str],
                  prefix: str = "", optional: bool = False) -> None:
    """Each key of ``kinds`` in ``data`` is of its kind; absent keys are an error unless
    ``optional``."""
    for key, kind in kinds.items():
        if key in data:
            _typed(path, prefix + key, data[key], kind)
        elif not optional:
            raise DataError(f"{path}: missing key {prefix}{key}")


def _check_seed_sets(metrics: pl.DataFrame, evaluation: dict[str, Any]) -> tuple[int, ...]:
    per_method = {m: tuple(sorted(set(g["seed"].to_list())))
                  for (m,), g in metrics.group_by("method")}
    distinct = set(per_method.values())
    if len(distinct) > 1:
        listing = "; ".join(f"{m}: {_seeds(per_method[m])}" for m in method_order(list(per_method)))
        raise DataError(f"mixed runs in metrics.parquet: methods have different seed sets "
                        f"({listing})")
    seeds = distinct.pop()
    expected = evaluation["protocol"]["seeds"]
    ok = len(seeds) == expected if isinstance(expected, int) else sorted(expected) == list(seeds)
    if not ok:
        raise DataError(f"mixed runs: metrics.parquet has seeds {_seeds(seeds)} but "
                        f"evaluation.json protocol.seeds is {expected}")
    return seeds


def _seeds(seeds: Iterable[int]) -> str:
    return ",".join(str(s) for s in seeds)


def _check_runs(metrics: pl.DataFrame, evaluation: dict[str, Any]) -> None:
    """Runs listed in evaluation.json = runs in the metrics, all from one protocol and store."""
    listed: set[tuple[str, int]] = set()
    for run in evaluation["runs"]:  # typed by _read_evaluation
        name = f"run {run['method']} seed {run['seed']}"
        listed.add((run["method"], run["seed"]))
        for section in ("protocol", "store"):
            _check_same(name, section, run.get(section), evaluation[section])
    found = {(m, int(s)) for m, s in metrics.select("method", "seed").unique().iter_rows()}
    for what, runs in (("lists runs without metrics", listed - found),
                       ("lacks runs that metrics.parquet has", found - listed)):
        if runs:
            shown = ", ".join(f"{m} seed {s}" for m, s in sorted(runs))
            raise DataError(f"mixed runs: evaluation.json {what}: {shown}")


def _check_same(name: str, section: str, own: Any, top: dict[str, Any]) -> None:
    # A run records the protocol and store it was trained on where evaluate knows them; any
    # key it records must agree with the folder's own, or the runs are not one experiment.
    if own is None:
        return
    if not isinstance(own, dict):
        raise DataError(f"evaluation.json: {name}: {section} must be an object")
    for key, value in own.items():
        if key in top and top[key] != value:
            raise DataError(f"mixed runs: {name} has {section}.{key} = {value!r}, "
                            f"evaluation.json has {top[key]!r}")


def _check_summary(summary: pl.DataFrame, metrics: pl.DataFrame) -> None:
    """The summary must be the metrics' own aggregate (else it is stale or from other runs)."""
    valid = metrics.filter(pl.col("value").is_not_null() & pl.col("value").is_not_nan())
    grouped = valid.group_by(list(_CELL)).agg(pl.col("value").mean().alias("m"),
                                               pl.len().alias("n"))
    own = {tuple(key): (float(m), int(n)) for *key, m, n in grouped.iter_rows()}
    theirs: dict[tuple[Any, ...], tuple[float, int]] = {}
    for row in summary.iter_rows(named=True):
        mean, n = row["mean"], row["n_seeds"] or 0
        if mean is not None and not math.isnan(mean) and n > 0:
            theirs[tuple(row[c] for c in _CELL)] = (float(mean), int(n))
    bad = [key for key in sorted(own.keys() | theirs.keys(), key=str)
           if not _agrees(own.get(key), theirs.get(key))]
    if bad:
        key = bad[0]
        raise DataError(f"summary.parquet does not match metrics.parquet in {len(bad)} cell(s), "
                        f"e.g. {'/'.join(map(str, key))}: summary {_show(theirs.get(key))}, "
                        f"metrics {_show(own.get(key))}")


def _agrees(a: tuple[float, int] | None, b: tuple[float, int] | None) -> bool:
    if a is None or b is None:
        return a is b
    return a[1] == b[1] and math.isclose(a[0], b[0], rel_tol=1e-6, abs_tol=1e-9)


def _show(cell: tuple[float, int] | None) -> str:
    return "no data" if cell is None else f"mean {cell[0]:.6g} over {cell[1]} seed(s)"
