"""Where the contact lies in the camera's view, on any store, real or simulated.

    python -m bench.contact_view STORE [STORE ...] [--json out.json]

For the contact frames of each store (the frames with annotated contact points), in the
camera frame of the stored clouds:

- the spread of the contact centroid: its standard deviation per axis, and the mean distance
  from the store's mean contact (what a model that always answers one point would miss by),
  absolute and relative to the cloud's own centroid (what is left once the model finds the
  cloud);
- the contact's visibility: the distance from the contact point nearest the cloud to the
  nearest of the frame's sampled points (p50, p90, and the shares beyond 10 and 25 mm; the
  sampled cloud's own spacing is a few mm).

A camera aimed near each contact keeps the contact near the view's centre; a fixed one sees
it move with the task, which makes the visual localisation a different problem. Compare
stores by these figures before comparing methods trained on them. Not a test: nothing is
asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.common import machine, run_main, write_json
from bench.signal_information import contact_centroids
from store import open_store
from store.errors import DataError


def contact_view(store: Path) -> dict:
    """The spread and visibility figures of one store's contact frames (mm)."""
    frames = open_store(store).frames()
    rows, centroid = contact_centroids(frames)  # (C,), (C, 3)
    if not len(rows):
        raise DataError(f"{store}: no frame with annotated contact points")
    points, offsets = frames.values["points"], frames.contact_offsets  # (F, M, 3) m, camera
    relative = centroid - points[rows].mean(1)
    nearest = np.array([cKDTree(points[i]).query(frames.contact_values[
        offsets[i]:offsets[i + 1]])[0].min() for i in rows]) * 1e3  # (C,) mm

    def spread(x: np.ndarray) -> float:
        return float(np.linalg.norm(x - x.mean(0), axis=1).mean() * 1e3)

    return {"store": str(store), "contact_frames": len(rows),
            "std_mm": [round(float(v), 1) for v in centroid.std(0) * 1e3],
            "constant_mm": round(spread(centroid), 1),
            "constant_relative_mm": round(spread(relative), 1),
            "nearest_p50_mm": round(float(np.median(nearest)), 1),
            "nearest_p90_mm": round(float(np.percentile(nearest, 90)), 1),
            "beyond_10mm": round(float((nearest > 10).mean()), 3),
            "beyond_25mm": round(float((nearest > 25).mean()), 3)}


def main() -> None:
    """Command line: print (and with --json write) each store's figures."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("stores", nargs="+", type=Path)
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args()
    print(machine())
    rows = [contact_view(s) for s in args.stores]
    print(f"\n{'store':<40} {'frames':>7} {'std x / y / z (mm)':>20} {'constant':>9} "
          f"{'rel. cloud':>10} {'nearest p50 / p90':>18} {'>10 mm':>7} {'>25 mm':>7}")
    for r in rows:
        std = " / ".join(f"{v:.0f}" for v in r["std_mm"])
        print(f"{r['store'][-40:]:<40} {r['contact_frames']:>7} {std:>20} "
              f"{r['constant_mm']:>9.1f} {r['constant_relative_mm']:>10.1f} "
              f"{r['nearest_p50_mm']:>8.1f} / {r['nearest_p90_mm']:<7.1f} "
              f"{r['beyond_10mm']:>7.3f} {r['beyond_25mm']:>7.3f}")
    if args.json:
        write_json(args.json, {"machine": machine(), "stores": rows})


if __name__ == "__main__":
    run_main(main)
