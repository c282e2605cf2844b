"""End-to-end latency of ``unic live`` at the sensors' 10 Hz, sustained over minutes of replay.

    python -m bench.live_latency                       # record 6 long episodes, replay them
    python -m bench.live_latency --recording DIR --run runs/unic/seed0 --minutes 3
    python -m bench.live_latency --gel-pictures        # tactile from raw gel pictures

Episodes of the simulated rig (``tiny`` preset, ``--episodes`` of about ``--minutes`` in all)
are recorded into a temporary folder (or ``--recording`` is used) and replayed one after the
other at their recorded rate through the live runner (``unic_platform.live.run_live``: ingest's
synchronisation online, crop, farthest-point sampling, the model, predictions written to an
MCAP file). Per frame: sync (waiting for the other streams), queue, crop, FPS, forward, publish
and the total from the cloud's arrival to its predictions written; p50 and p99 over every
frame, frames dropped, against the paper's 1.0-1.5 ms model time and the 100 ms frame budget.
Goal: p99 below 30 ms end to end, no frame dropped. Weights are random unless ``--run`` names a
trained model (latency does not depend on them); torch uses ``--threads``, ONNX Runtime one
thread per single frame (``unic.infer``). With ``--gel-pictures`` the rig also records the
gels' raw pictures (25 Hz) and tactile is read from them, through the marker tracker online,
as a rig whose GelSight driver publishes pictures would be served. ``--json`` writes the
figures with the machine and the settings (seed, episodes, threads, minutes, ...).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import machine, run_main, write_figures
from ingest import load_ingest_config
from ingest.config import IngestConfig
from record.sim import load_rig_config
from record.sim.dataset import record_dataset
from record.sim.rig import GEL_IMAGE_STREAMS
from store.modalities import contract_shapes
from unic.infer import ContactEstimator
from unic.model import UNIC, ModelConfig
from unic_platform.live import STAGES, LiveConfig, LiveReport, McapSink, ReplaySource, run_live

PAPER_MS = (1.0, 1.5)
"""The paper's model time per frame (RTX 3080)."""
BUDGET_MS = 100.0
"""One frame period at 10 Hz."""
GOAL_P99_MS = 30.0


def recording(folder: Path, episodes: int, minutes: float, seed: int,
              gel_pictures: bool = False) -> list[Path]:
    """Record ``episodes`` episodes of about ``minutes`` in all at 10 Hz into ``folder`` (with
    the gels' raw pictures beside their marker fields if ``gel_pictures``)."""
    frames = round(minutes * 600 / episodes) + 5
    cfg = load_rig_config("tiny", overrides={"dataset": {
        "seen_episodes": episodes, "unseen_episodes": 0, "frames": [frames, frames + 10],
        "no_contact_frames": [frames, frames + 10]},
        "gel_images": {"enabled": gel_pictures}})
    record_dataset(cfg, folder, seed)
    return sorted(folder.glob("*.mcap"))


def ingest_config(gel_pictures: bool) -> IngestConfig:
    """The default ingest config; with ``gel_pictures``, tactile read from the gels' raw
    pictures (tracked online by ``unic live``) instead of their marker fields."""
    if not gel_pictures:
        return load_ingest_config()
    return load_ingest_config(overrides={"topics": {
        f"tactile_{pad}": GEL_IMAGE_STREAMS[f"gel_image_{pad}"][0] for pad in ("left", "right")}})


def estimator(run: str | None, backend: str | None) -> ContactEstimator:
    """The trained model of ``run``, or the default model with random weights (seeded); not
    warmed up here: ``run_live`` prepares every set of missing modalities."""
    if run:
        return ContactEstimator.load(run, backend=backend, warm_up=False)  # type: ignore[arg-type]
    torch.manual_seed(0)
    return ContactEstimator(UNIC(ModelConfig(), contract_shapes()), backend=backend)  # type: ignore[arg-type]


def main() -> None:
    """Command line: record or take the episodes, replay them live and print the latencies."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--recording", type=Path, help="folder of .mcap episodes (default: record)")
    p.add_argument("--run", help="a trained run folder or checkpoint (default: random weights)")
    p.add_argument("--minutes", type=float, default=3.2, help="replay at least this long")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--backend", choices=("onnx", "trace", "eager"))
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--gel-pictures", action="store_true",
                   help="serve tactile from the gels' raw pictures (25 Hz), tracked online")
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(machine() + f"; torch {torch.__version__}, {args.threads} threads")
    with tempfile.TemporaryDirectory(prefix="unic-live-bench-") as tmp:
        files = (sorted(args.recording.glob("*.mcap")) if args.recording
                 else recording(Path(tmp) / "rec", args.episodes, args.minutes, args.seed,
                                args.gel_pictures))
        est = estimator(args.run, args.backend)
        cfg, live = ingest_config(args.gel_pictures), LiveConfig(speed=1.0)
        total, replayed = LiveReport(), 0.0
        for i, path in enumerate(files):
            source = ReplaySource(path, cfg, live.speed)
            replayed += (source.events[-1].log_ns - source.events[0].log_ns) * 1e-9
            report = run_live(est, source, [McapSink(Path(tmp) / f"pred-{i}.mcap", {})], cfg,
                              live)
            for key in ("frames", "served", "dropped", "rejected"):
                setattr(total, key, getattr(total, key) + getattr(report, key))
            for stage in STAGES:
                total.latency[stage] += report.latency[stage]
            print(f"  {path.name}: {report.frames} frames, p99 total "
                  f"{report.percentiles()['total'][1]:.1f} ms", flush=True)
    stats = total.percentiles()
    print(f"\n{replayed / 60:.1f} min of replay at 10 Hz ({len(files)} episodes), backend "
          f"{est.backend}, {time.strftime('%Y-%m-%d')}")
    print(total.summary())
    p50, p99 = stats["total"]
    print(f"\nend to end p50 {p50:.1f} ms, p99 {p99:.1f} ms: {p99 / BUDGET_MS:.0%} of the "
          f"{BUDGET_MS:.0f} ms frame budget (goal p99 < {GOAL_P99_MS:.0f} ms: "
          f"{'met' if p99 < GOAL_P99_MS and total.dropped == 0 else 'not met'}, "
          f"{total.dropped} dropped); forward p50 {stats['forward'][0]:.2f} ms against the "
          f"paper's {PAPER_MS[0]}-{PAPER_MS[1]} ms")
    print(machine())
    if args.json:
        write_figures(
            args.json, args, replayed_minutes=replayed / 60, replayed_episodes=len(files),
            used_backend=est.backend, frames=total.frames, served=total.served,
            dropped=total.dropped, rejected=total.rejected,
            p50_ms={s: v[0] for s, v in stats.items()},
            p99_ms={s: v[1] for s, v in stats.items()},
            max_ms={s: float(np.max(v)) for s, v in total.latency.items() if v})


if __name__ == "__main__":
    run_main(main)
