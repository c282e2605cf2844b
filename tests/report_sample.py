"""A small synthetic results folder in the contract format, for tests and layout previews.

The numbers are made up (a seeded pattern shaped like the paper's: masked fusion robust,
the unmasked model collapsing without tactile, E2E and visual behind) and ``evaluation.json``
says so in its provenance. Nothing here is a measurement; never publish it as one.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import polars as pl

from evaluate.runner import summarise
from reports.labels import OBJECTS, PAPER_METHODS, not_applicable
from store.schema import CONDITIONS, METRICS, TABLE_ONE_GROUPS

__all__ = ["SAMPLE_TOOL", "sample_metrics", "write_sample_results", "write_sample_signal"]

SAMPLE_TOOL = "tests.report_sample (synthetic numbers, not a measurement)"

# Value with all modalities on seen objects, per metric and method; unseen objects x2.
_BASE = {
    "chamfer_mm": {"unic": 10.0, "unic_nomask": 8.0, "e2e": 30.0, "visual": 18.0},
    "point_mm": {"unic": 16.0, "unic_nomask": 14.0, "e2e": 17.0, "visual": 22.0},
    "noncontact_mae": {"unic": 0.02, "unic_nomask": 0.006, "visual": 0.05},
    "miss_rate": {"unic": 0.02, "unic_nomask": 0.01, "e2e": 0.0, "visual": 0.05},
}
# Factor per condition (All, Rotation, Tac, FT, FT & Tac); location metrics vs no-contact MAE.
_FACTOR = {
    "location": {"unic": (1, 1.0, 1.08, 1.02, 1.1), "unic_nomask": (1, 1.8, 20, 1.7, 22),
                 "e2e": (1, 1.01, 1.1, 0.98, 1.05), "visual": (1, 1.01, 1, 1, 1)},
    "contact": {"unic": (1, 2.0, 1.0, 3.5, 4.0), "unic_nomask": (1, 13, 15, 17, 17),
                "e2e": (1, 1, 1, 1, 1), "visual": (1, 1.0, 1, 1, 1)},
}


def sample_metrics(methods: Sequence[str] = PAPER_METHODS, seeds: Sequence[int] = (0, 1, 2),
                   rng_seed: int = 0) -> pl.DataFrame:
    """Tidy ``metrics.parquet`` rows (validation and final) for ``methods`` x ``seeds``."""
    rng = np.random.default_rng(rng_seed)
    rows = []
    for method in methods:
        for seed in seeds:
            for spec in METRICS:
                base = _BASE[spec.name].get(method, _BASE[spec.name]["unic"])
                kind = "contact" if spec.name == "noncontact_mae" else "location"
                factors = _FACTOR[kind].get(method, _FACTOR[kind]["unic"])
                for objects in OBJECTS:
                    for cond, factor in zip(CONDITIONS, factors, strict=True):
                        if not_applicable(method, cond.name, spec.name):
                            continue
                        value = base * factor * (2.0 if objects == "unseen" else 1.0)
                        value *= 1.0 + 0.03 * float(rng.standard_normal())
                        for source, drift in (("validation", 1.0), ("final", 1.02)):
                            rows.append({
                                "method": method, "seed": seed, "objects": objects,
                                "subset": spec.subset, "condition": cond.name,
                                "metric": spec.name, "value": value * drift,
                                "n_frames": 120 if objects == "seen" else 80, "source": source})
    return pl.DataFrame(rows, schema_overrides={"seed": pl.Int64, "n_frames": pl.Int64})


def _timing(methods: Sequence[str]) -> pl.DataFrame:
    rows = [{"method": m, "condition": c.name, "device": "cpu", "threads": 2, "points": 1024,
             "passes": 100, "mean_ms": 4.0 + i + 0.1 * j, "std_ms": 0.2}
            for i, m in enumerate(methods) for j, c in enumerate(CONDITIONS)
            if not not_applicable(m, c.name)]
    return pl.DataFrame(rows, schema_overrides={"threads": pl.Int64, "points": pl.Int64,
                                                "passes": pl.Int64})


def _dataset() -> pl.DataFrame:
    counts = {"seen": (40, 32, 8, 6, 3, 2), "unseen": (10, 0, 10, 8, 4, 2)}
    rows = [{"objects": o, "group": g, "episodes": e, "frames": e * 25}
            for o, values in counts.items() for g, e in zip(TABLE_ONE_GROUPS, values, strict=True)]
    return pl.DataFrame(rows, schema_overrides={"episodes": pl.Int64, "frames": pl.Int64})


def write_sample_results(folder: str | Path, methods: Sequence[str] = PAPER_METHODS,
                         seeds: Sequence[int] = (0, 1, 2)) -> Path:
    """Write a complete, consistent synthetic results folder to ``folder``; returns it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    metrics = sample_metrics(methods, seeds)
    metrics.write_parquet(folder / "metrics.parquet")
    summarise(metrics).write_parquet(folder / "summary.parquet")
    _timing(methods).write_parquet(folder / "timing.parquet")
    _dataset().write_parquet(folder / "dataset.parquet")
    evaluation = {
        "protocol": {"epochs": 20, "val_every": 2, "last_k": 3, "seeds": list(seeds)},
        "store": {"path": "data/store", "version": "v000001"},
        "runs": [{"method": m, "seed": s, "store": {"version": "v000001"}}
                 for m in methods for s in seeds],
        "provenance": {"tool": SAMPLE_TOOL, "tool_version": "0", "git_commit": None,
                       "python": "3.11", "machine": "synthetic"},
    }
    (folder / "evaluation.json").write_text(json.dumps(evaluation, indent=2))
    return folder


def write_sample_signal(folder: str | Path) -> Path:
    """Write a ``signal_information.json`` in ``bench.signal_information``'s format into the
    results folder ``folder``, from the store its ``evaluation.json`` names; returns its path."""
    folder = Path(folder)
    store = json.loads((folder / "evaluation.json").read_text())["store"]
    info = {
        "store": store["path"], "version": store["version"], "epochs": 5, "seed": 0,
        "dropout": 0.25, "target_frame": "gripper", "between_episode_share": {"wrench": 0.5},
        "rows": [{"target": "contact point (gripper frame)", "inputs": ["wrench", "tactile"],
                  "train_mm": 10.0, "seen_mm": 20.5, "unseen_mm": 22.25}],
    }
    path = folder / "signal_information.json"
    path.write_text(json.dumps(info, indent=2))
    return path
