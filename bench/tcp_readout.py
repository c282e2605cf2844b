"""How well the trunk of a run trained with ``model.tcp_aux`` locates the gripper in the cloud.

    python -m bench.tcp_readout RUNS [--frames 1500] [--json out.json]

For every run under ``RUNS`` (a ``unic train`` output folder) whose model has the TCP readout,
the distance (mm) between the readout of its global feature and the store's TCP position in
the camera frame: on a sample of ``--frames`` train frames (seen objects, drawn with
``bench.common.SAMPLE_SEED``) and on the validation split, all modalities present. Compare with
``bench.signal_information``'s "TCP position (camera frame): points", a network trained for
that alone. ``--json`` writes the rows with the machine and the settings. Not a test: nothing
is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import polars as pl
import torch

from bench.common import SAMPLE_SEED, machine, run_main, sample_frames, write_figures
from evaluate.runner import find_runs, open_runs_store
from store.errors import DataError
from store.schema import OBJECT_SETS
from unic.checkpoint import build_model, read_checkpoint
from unic.data import FrameSet, load_frames
from unic.model import UNIC
from unic.validate import load_validation, predict


def readout_error(model: UNIC, frames: FrameSet) -> np.ndarray:
    """Per frame with a TCP pose, the readout's distance to it (mm)."""
    with torch.inference_mode():
        tcp = model.tcp_position(predict(model, frames, with_global=True))  # (F, 3) m
    err = (tcp - frames.inputs["tcp_pose"][:, :3]).norm(dim=1) * 1000
    return err[frames.present["tcp_pose"]].numpy()


def table(runs: Path, n_frames: int) -> pl.DataFrame:
    """Rows: method, seed, split, objects, mean_mm, median_mm, frames."""
    found = list(find_runs(runs))
    store, labels = open_runs_store(found)
    train = sample_frames(load_frames(store, "train", labels), n_frames)
    val = load_validation(store, labels)
    sets = [("train", "seen", train)] + [
        ("val", o, val.select(np.flatnonzero(val.objects == o))) for o in OBJECT_SETS]
    rows = []
    for run in found:
        model = build_model(read_checkpoint(run.folder))
        if model.tcp_readout is None:
            continue
        for split, objects, frames in sets:
            err = readout_error(model, frames)
            if not len(err):  # no frame of this set has a pose
                continue
            rows.append({"method": run.method, "seed": run.seed, "split": split,
                         "objects": objects, "mean_mm": float(err.mean()),
                         "median_mm": float(np.median(err)), "frames": len(err)})
    if not rows:
        raise DataError(f"{runs}: no run has a TCP readout (train with --set model.tcp_aux=W)")
    return pl.DataFrame(rows)


def main() -> None:
    """Command line: print (and with --json write) the readout errors per run and set."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", type=Path)
    p.add_argument("--frames", type=int, default=1500, help="train frames to score")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args()
    print(machine())
    rows = table(args.runs, args.frames)
    with pl.Config(tbl_rows=-1, tbl_cols=-1, float_precision=1):
        print(rows)
        print(rows.group_by("method", "split", "objects", maintain_order=True)
              .agg(pl.col("mean_mm").mean(), pl.col("median_mm").mean()))
    if args.json:
        write_figures(args.json, args, sample_seed=SAMPLE_SEED, rows=rows.to_dicts())


if __name__ == "__main__":
    run_main(main)
