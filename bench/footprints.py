"""What the simulated gels' footprints can tell about the grasp: coverage, position, orientation.

    python -m bench.footprints [--preset bench] [--episodes 300] [--seed 0] [--json out.json]

For the first ``--episodes`` contact episodes of a preset's plan (recording seed ``--seed``),
the grasp is built as the recorder builds it, and for each pad's footprint (the cells of the
gel the object presses, docs/recording.md, "Tactile") the figures are:

- coverage: the share of the pad's cells in the footprint. A face larger than the pad covers
  all of it and shows neither where the object sits nor how it is turned; a partial footprint
  shows an edge, a strip or a patch whose place and direction move with the in-hand pose;
- the footprint's centroid on the pad (mm), and its spread over the grasps;
- its elongation (the ratio of its principal axes' lengths) and, for the elongated ones
  (> 1.5), how alike their directions on the pad are: the mean resultant length of the
  doubled angles (a direction is an angle modulo 180 degrees), 1 when every footprint points
  the same way, near 0 when the directions are spread evenly.

Per object, and over all. This measures the rig's signal, not a model. Not a test: nothing is
asserted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench.common import machine, run_main, write_json
from record.sim import load_rig_config
from record.sim.contact import pad_grid
from record.sim.gel import Footprint
from record.sim.rig import NO_CONTACT, build_world, plan_episodes

FULL = 0.95
"""A footprint covering at least this share of the pad is a full one."""
ELONGATED = 1.5


def shape(fp: Footprint) -> tuple[float, float, float, float]:
    """Centroid x, y (mm), elongation and principal direction (degrees in [0, 180)) of ``fp``."""
    cells = fp.cells
    centre = cells.mean(0)
    if len(cells) < 3:
        return *centre, np.nan, np.nan
    values, vectors = np.linalg.eigh(np.cov((cells - centre).T))
    major = vectors[:, 1]
    return (*centre, float(np.sqrt(values[1] / max(values[0], 1e-12))),
            float(np.degrees(np.arctan2(major[1], major[0])) % 180))


def summarise(coverage: np.ndarray, shapes: np.ndarray) -> dict[str, float]:
    """The figures of a set of footprints: coverage (F,), shapes (F, 4) from :func:`shape`."""
    elongated = shapes[:, 2] > ELONGATED
    doubled = np.radians(2 * shapes[elongated, 3])
    alike = np.hypot(np.cos(doubled).mean(), np.sin(doubled).mean()) if elongated.any() else 1.0
    return {"footprints": len(coverage), "coverage_median": float(np.median(coverage)),
            "full_share": float((coverage >= FULL).mean()),
            "half_or_less_share": float((coverage <= 0.5).mean()),
            "centroid_std_mm": [float(v) for v in shapes[:, :2].std(0)],
            "elongated_share": float(elongated.mean()),
            "direction_alike": float(alike)}


def footprints(preset: str, episodes: int, seed: int) -> dict:
    """The figures per object and over all, for the preset's first contact episodes."""
    cfg = load_rig_config(preset)
    specs = [s for s in plan_episodes(cfg, seed) if s.scenario not in NO_CONTACT][:episodes]
    cells = len(pad_grid(cfg.physics.tactile.cell))
    objects, coverage, shapes = [], [], []
    for spec in specs:
        scenario, _ = build_world(spec, cfg, spec.frames / cfg.timing.rate_hz)
        for fp in scenario.grasp.footprints.values():
            objects.append(spec.object)
            coverage.append(len(fp) / cells)
            shapes.append(shape(fp))
    objects, coverage, shapes = np.array(objects), np.array(coverage), np.array(shapes)
    per_object = {o: summarise(coverage[objects == o], shapes[objects == o])
                  for o in dict.fromkeys(objects.tolist())}
    return {"preset": preset, "seed": seed, "episodes": len(specs), "pad_cells": cells,
            "all": summarise(coverage, shapes), "objects": per_object}


def main() -> None:
    """Command line: print (and with --json write) the footprint figures."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="bench")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args()
    print(machine())
    tic = time.perf_counter()
    info = footprints(args.preset, args.episodes, args.seed)
    info["machine"], info["seconds"] = machine(), time.perf_counter() - tic
    print(f"preset {info['preset']}, seed {info['seed']}: {info['episodes']} contact episodes, "
          f"{info['pad_cells']} cells per pad, {info['seconds']:.0f} s\n")
    print(f"{'object':<14} {'pads':>5} {'coverage':>9} {'full':>6} {'<= half':>8} "
          f"{'centroid std x / y (mm)':>24} {'elongated':>10} {'directions alike':>17}")
    for name, r in {**info["objects"], "all": info["all"]}.items():
        std = " / ".join(f"{v:.1f}" for v in r["centroid_std_mm"])
        print(f"{name:<14} {r['footprints']:>5} {r['coverage_median']:>9.2f} "
              f"{r['full_share']:>6.2f} {r['half_or_less_share']:>8.2f} {std:>24} "
              f"{r['elongated_share']:>10.2f} {r['direction_alike']:>17.2f}")
    if args.json:
        write_json(args.json, info)


if __name__ == "__main__":
    run_main(main)
