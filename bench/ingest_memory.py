"""Peak memory of ``unic ingest`` against the number of recordings, with and without tactile.

    python -m bench.ingest_memory --counts 200 2000 --workers 2 --json memory.json

For each count and each variant (tactile topics present or absent) it writes that many small
recordings (3 frames, 1,100-point clouds, through ``record.writer``) with their sidecars into
a temporary folder, ingests them into a fresh store with ``/usr/bin/time -v python -m
unic_platform ingest`` and reads "Maximum resident set size" (the largest process of the run:
the parent, which joins and writes every episode). Without tactile topics every recording
waits for the store's layout until the end of the run (``ingest.spool``), the case that used
to hold every frame in memory. Not a test: nothing is asserted; docs/ingest.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine, measured_ingest, run_main, write_json


def write_recordings(folder: Path, count: int, tactile: bool) -> None:
    """``count`` small recordings with static sidecars (ids ``ep-00000`` …) into ``folder``."""
    from record.annotation import ContactAnnotation, sidecar_path, write_annotation
    from record.writer import (
        EpisodeWriter,
        image_32fc2,
        pointcloud2,
        pose_stamped,
        wrench_stamped,
    )
    from store.contract import EpisodeInfo
    from store.modalities import modality, role

    rng = np.random.default_rng(0)
    cloud = rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (1100, 3))
    t0 = 1_767_225_600_000_000_000
    for i in range(count):
        name = f"ep-{i:05d}"
        path = folder / f"{name}.mcap"
        info = EpisodeInfo(name, "block", "seen", "point", "table", "sim", i)
        with EpisodeWriter(path, info) as w:
            for k in range(3):
                s = t0 + k * 100_000_000
                w.write("points", pointcloud2(s, role("points").frame_id, cloud), s)
                w.write("ee_pose", pose_stamped(s, role("ee_pose").frame_id, np.zeros(3),
                                                np.array([0.0, 0.0, 0.0, 1.0])), s)
                w.write("wrench", wrench_stamped(s, role("wrench").frame_id, np.ones(3),
                                                 np.ones(3)), s)
                if tactile:
                    for side in ("tactile_left", "tactile_right"):
                        w.write(side, image_32fc2(s, role(side).frame_id, np.zeros(
                            modality("tactile").sample_shape)), s)  # (7, 9, 2) mm
        # a program's ground truth ("geometry"): not a person's pick, so not checked to lie
        # on the cloud (the cloud here is noise around the point)
        write_annotation(sidecar_path(path), ContactAnnotation(
            name, "block", "seen", "point", "table", points=np.array([[0.0, 0.0, 0.5]]),
            annotator="bench.ingest_memory", source="geometry"))


def measure(count: int, tactile: bool, workers: int) -> dict[str, Any]:
    """Write, ingest in a process of its own and return the figures of one run."""
    with tempfile.TemporaryDirectory(prefix="unic-mem-") as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        write_recordings(data, count, tactile)
        seconds, rss = measured_ingest([data], Path(tmp) / "store", workers,
                                       "--config", str(_config(Path(tmp), tactile)))
        return {"recordings": count, "tactile": tactile, "workers": workers,
                "seconds": round(seconds, 1), "peak_rss_mb": round(rss, 1)}


def _config(folder: Path, tactile: bool) -> Path:
    """An ingest config that does not require the tactile topics (for the bare variant)."""
    path = folder / "ingest.toml"
    required = '["points", "ee_pose", "wrench", "tactile_left", "tactile_right"]' if tactile \
        else '["points", "ee_pose", "wrench"]'
    path.write_text(f"required = {required}\n")
    return path


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[200, 2000])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    rows = []
    for tactile in (True, False):
        for count in args.counts:
            row = measure(count, tactile, args.workers)
            print(json.dumps(row), flush=True)
            rows.append(row)
    print(f"machine: {machine()}")
    if args.json:
        write_json(args.json, {"machine": machine(), "runs": rows})


if __name__ == "__main__":
    run_main(main)
