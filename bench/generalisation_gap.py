"""Train versus validation accuracy of trained runs, per test-time condition.

    python -m bench.generalisation_gap RUNS [--frames 1500] [--seed 0] [--json out.json]

For every method's run of seed ``--seed`` under ``RUNS`` (a ``unic train`` output folder), the
metric grid of ``unic.validate.evaluate_grid`` on a sample of ``--frames`` train frames (seen
objects) and on the seen validation frames, under all modalities and with tactile and
force-torque removed. A model that learned contact geometry scores alike on both; one that
memorised its training episodes scores far better on train. The frame sample is drawn with a
fixed seed (``bench.common.SAMPLE_SEED``). ``--json`` writes the rows with the machine and
the settings. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import polars as pl

from bench.common import (
    SAMPLE_SEED,
    machine,
    run_main,
    runs_of_seed,
    sample_frames,
    write_figures,
)
from evaluate.runner import open_runs_store
from store.schema import METRICS
from unic.checkpoint import build_model, read_checkpoint
from unic.data import load_frames
from unic.validate import evaluate_grid, load_validation

CONDITIONS = ("all", "no_tactile", "no_wrench", "no_wrench_tactile")
SHOWN = {m.subset: m.name for m in METRICS if m.accuracy}
"""Subset -> the accuracy metric its table reports."""


def gap(runs: Path, n_frames: int, seed: int) -> pl.DataFrame:
    """Tidy rows: method, split, subset, condition, metric, value."""
    found = runs_of_seed(runs, seed)
    store, labels = open_runs_store(found)
    train = sample_frames(load_frames(store, "train", labels), n_frames)
    val = load_validation(store, labels)
    val = val.select(np.flatnonzero(val.objects == "seen"))
    tables = []
    for run in found:
        model = build_model(read_checkpoint(run.folder))
        for split, frames in (("train", train), ("val", val)):
            grid = evaluate_grid(model, frames, CONDITIONS).filter(pl.col("objects") == "seen")
            tables.append(grid.with_columns(pl.lit(run.method).alias("method"),
                                            pl.lit(split).alias("split")))
    rows = pl.concat(tables)
    shown = pl.any_horizontal(*[(pl.col("subset") == s) & (pl.col("metric") == m)
                                for s, m in SHOWN.items()])
    return rows.filter(shown).select("method", "split", "subset", "condition", "metric", "value")


def main() -> None:
    """Command line: print (and with --json write) the train and validation metrics."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", type=Path)
    p.add_argument("--frames", type=int, default=1500, help="train frames to score")
    p.add_argument("--seed", type=int, default=0, help="which seed's runs")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args()
    print(machine())
    rows = gap(args.runs, args.frames, args.seed)
    with pl.Config(tbl_rows=-1, tbl_cols=-1, float_precision=3):
        for metric in SHOWN.values():
            table = (rows.filter(pl.col("metric") == metric)
                     .pivot(on="condition", index=["method", "split"], values="value")
                     .sort("method", "split"))
            if len(table):
                print(f"\n{metric} (seen objects)\n{table}")
    if args.json:
        write_figures(args.json, args, sample_seed=SAMPLE_SEED, rows=rows.to_dicts())


if __name__ == "__main__":
    run_main(main)
