"""How large the predicted contact patches are, and how the Chamfer distance splits.

    python -m bench.patch_size RUNS [RUNS ...] [--seed 0] [--json out.json]

For every run of seed ``--seed`` with an affordance map (the sampling head: not E2E) under
each ``RUNS`` folder (a ``unic train`` output), on the validation frames of the all-contact
subset that have a true patch (the frames the Chamfer distance scores), all modalities
present, seen and unseen objects:

- the points in the predicted patch (affordance > the model's threshold, the paper's 0; a
  miss counts 0) and in the true one, mean and median;
- the two halves of the Chamfer distance, as the metrics score the patch (an empty patch by
  its highest point): *accuracy*, the mean distance of the predicted points to the true
  patch, and *completeness*, that of the true points to the predicted patch. The Chamfer
  distance is their mean.

A lower Chamfer distance can come from a patch in the right place or from a larger patch
that hedges over the uncertain location (completeness falls, accuracy rises): the split
tells which. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bench.common import machine, run_main, runs_of_seed, write_figures
from evaluate.runner import open_runs_store
from store.schema import CONDITIONS, OBJECT_SETS
from unic.checkpoint import build_model, read_checkpoint
from unic.metrics import chamfer_halves
from unic.validate import load_validation, predict


def halves(points: torch.Tensor, pred: torch.Tensor, true: torch.Tensor) -> tuple[float, float]:
    """Accuracy and completeness (mm, :func:`unic.metrics.chamfer_halves`: the metric's own
    halves) of one frame's predicted points ``pred`` (M,) bool against its true ones ``true``
    (M,) bool, both among ``points`` (M, 3) m."""
    cloud = points[None]  # (1, M, 3): the masks pick each set's points
    accuracy, completeness = chamfer_halves(cloud, pred[None], cloud, true[None])
    return 1000.0 * accuracy.item(), 1000.0 * completeness.item()


def patch_rows(runs: Path, seed: int) -> list[dict[str, object]]:
    """One row per run with a map and object set with scored frames (a store may have no
    unseen objects): sizes, miss rate, the Chamfer halves."""
    found = runs_of_seed(runs, seed)
    store, labels = open_runs_store(found)
    frames = load_validation(store, labels)
    true = frames.labels > 0  # (F, M)
    scored = frames.subsets["all_contact"] & true.any(1).numpy()  # a true patch: contact
    points = frames.inputs["points"]
    rows = []
    for run in found:
        model = build_model(read_checkpoint(run.folder))
        if not model.head.produces_map:
            continue
        affordance = predict(model, frames, CONDITIONS[0])
        pred, empty = model.head.scored_patch(affordance)
        size = torch.where(empty, 0, pred.sum(1)).numpy()  # a miss's patch has no point
        for objects in OBJECT_SETS:
            rows_of = np.flatnonzero(scored & (frames.objects == objects))
            if not len(rows_of):  # no scored frame of this object set
                continue
            split = np.array([halves(points[i], pred[i], true[i]) for i in rows_of])
            rows.append({
                "runs": str(runs), "method": run.method, "seed": seed, "objects": objects,
                "frames": len(rows_of),
                "pred_points_mean": float(size[rows_of].mean()),
                "pred_points_median": float(np.median(size[rows_of])),
                "true_points_mean": float(true[rows_of].sum(1).float().mean()),
                "true_points_median": float(true[rows_of].sum(1).float().median()),
                "miss_pct": 100.0 * float(empty[rows_of].float().mean()),
                "accuracy_mm": float(split[:, 0].mean()),
                "completeness_mm": float(split[:, 1].mean()),
                "chamfer_mm": float(split.mean()),
            })
    return rows


def main() -> None:
    """Command line: print (and with --json write) the patch sizes and Chamfer halves."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--seed", type=int, default=0, help="which seed's runs")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args()
    print(machine())
    rows = [row for runs in args.runs for row in patch_rows(runs, args.seed)]
    print(f"\n{'runs':<28} {'method':<12} {'objects':<7} {'frames':>6} {'pred pts':>13} "
          f"{'true pts':>13} {'miss':>6} {'accuracy':>9} {'complete':>9} {'chamfer':>8}")
    for r in rows:
        print(f"{Path(str(r['runs'])).name:<28} {r['method']:<12} {r['objects']:<7} "
              f"{r['frames']:>6} {r['pred_points_mean']:>6.1f} ({r['pred_points_median']:>4.0f})"
              f" {r['true_points_mean']:>6.1f} ({r['true_points_median']:>4.0f})"
              f" {r['miss_pct']:>5.1f}% {r['accuracy_mm']:>9.1f} {r['completeness_mm']:>9.1f}"
              f" {r['chamfer_mm']:>8.1f}")
    print("(points: mean (median); distances in mm)")
    if args.json:
        write_figures(args.json, args, rows=rows)


if __name__ == "__main__":
    run_main(main)
