"""Benchmark of `unic record`: episodes/s, frames/s and disk size per preset.

The ratio reported is the real-time factor: seconds of 10 Hz recording produced per wall-clock
second. A per-stage split (simulation and ray casting vs MCAP serialisation) is measured in
this process on the first episodes, to show where the time goes.

    python -m bench.record_speed --presets tiny demo bench paper --workers 2
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from bench.common import machine, run_main
from record.sim import load_rig_config
from record.sim.dataset import record_dataset
from record.sim.rig import plan_episodes, simulate_episode
from record.writer import EpisodeWriter


def stage_split(preset: str, episodes: int = 6) -> tuple[float, float]:
    """Seconds per frame spent simulating and spent writing MCAP (one process)."""
    cfg = load_rig_config(preset)
    sim = write = 0.0
    frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        for spec in plan_episodes(cfg, seed=0)[:episodes]:
            t0 = time.perf_counter()
            ep = simulate_episode(spec, cfg)
            t1 = time.perf_counter()
            with EpisodeWriter(Path(tmp) / f"{spec.episode_id}.mcap", ep.info) as w:
                for m in ep.messages:
                    w.write(m.role, m.content, m.log_ns)
            write += time.perf_counter() - t1
            sim += t1 - t0
            frames += sum(m.role == "points" for m in ep.messages)
    return sim / frames, write / frames


def main() -> None:
    """Command line: record each preset and print its speed and size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "demo"])
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep recordings here")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(f"{'preset':8s} {'episodes':>8s} {'frames':>7s} {'episodes/s':>10s} {'frames/s':>9s} "
          f"{'x real time':>11s} {'size GB':>8s} {'wall s':>7s}")
    for preset in args.presets:
        root = Path(tempfile.mkdtemp()) if args.out is None else args.out
        out = root / preset
        try:
            s = record_dataset(load_rig_config(preset), out, seed=0, preset=preset,
                               overwrite=True, workers=args.workers)
            rate = s.frames / s.seconds
            print(f"{preset:8s} {s.episodes:8d} {s.frames:7d} {s.episodes / s.seconds:10.2f} "
                  f"{rate:9.1f} {rate / 10.0:11.1f} {s.bytes / 1e9:8.2f} {s.seconds:7.1f}")
        finally:
            if args.out is None:
                shutil.rmtree(root)
    sim, write = stage_split(args.presets[0])
    print(f"per frame, one process: simulate + ray-cast {sim * 1e3:.1f} ms, "
          f"MCAP write {write * 1e3:.1f} ms (write/simulate = {write / sim:.2f})")


if __name__ == "__main__":
    run_main(main)
