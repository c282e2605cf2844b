"""Marker tracking accuracy: ingest's tracker against the simulated rig's true marker field.

    python -m bench.marker_tracking --episodes 20 --json reports/marker_tracking.json

The rig (``tiny`` plan, seed 0, gel pictures on) renders each pad's gel as a GelSight Mini
picture from its own marker field (``record/sim/gelimage.py``: illumination gradient +-15 %,
blur sigma 1 px, noise sigma 3 grey levels); the tracker (``ingest/markers.py``) follows the
markers from the unloaded reference picture. Per encoding (raw rgb8, JPEG at quality 90 and
75) it prints the RMS, 99th percentile and largest error in pixels and mm over every tracked
marker, the share of markers lost (out of view, or left rather than risk a swap; and of
those, the ones whose true position was inside the picture) and the tracking time per
picture. Not a test: tests/test_ingest_rigs.py holds the 0.2 px bound.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bench.common import machine, run_main, write_json
from ingest.config import GelImageConfig
from ingest.markers import detect, order_grid, track
from record.sim import load_rig_config
from record.sim.config import GelImageParams
from record.sim.rig import plan_episodes, simulate_episode


def episodes(count: int, seed: int) -> list[tuple[list[np.ndarray], np.ndarray]]:
    """Per pad of the first ``count`` episodes: the grey pictures in stamp order (the
    reference first) and the true fields (S, H, W, 2) mm of the loaded ones."""
    cfg = replace(load_rig_config("tiny"), gel_images=GelImageParams(enabled=True))
    specs = plan_episodes(replace(cfg, dataset=replace(
        cfg.dataset, seen_episodes=max(count, 1), unseen_episodes=0)), seed)[:count]
    out = []
    for spec in specs:
        messages = simulate_episode(spec, cfg).messages
        for pad in ("left", "right"):
            pictures = [np.frombuffer(c["data"], np.uint8).reshape(c["height"], c["width"], 3)
                        for c in _stamped(messages, f"gel_image_{pad}")]
            fields = np.stack([np.frombuffer(c["data"], "<f4").reshape(c["height"],
                                                                        c["width"], 2)
                               for c in _stamped(messages, f"gel_truth_{pad}")])
            out.append((pictures, fields))
    return out


def _stamped(messages: list, role: str) -> list[dict]:
    """The contents of ``role``'s messages in header-stamp order."""
    found = [m.content for m in messages if m.role == role]
    return sorted(found, key=lambda c: (c["header"]["stamp"]["sec"],
                                        c["header"]["stamp"]["nanosec"]))


def _grey(picture: np.ndarray, quality: int | None) -> np.ndarray:
    if quality is None:
        return cv2.cvtColor(picture, cv2.COLOR_RGB2GRAY)
    ok, data = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)


def measure(data: list[tuple[list[np.ndarray], np.ndarray]], quality: int | None,
            gel: GelImageConfig) -> dict[str, float]:
    """Error and loss figures of the tracker on ``data`` (JPEG at ``quality``, or raw)."""
    errors, lost, in_view, markers, seconds, pictures = [], 0, 0, 0, 0.0, 0
    for shots, fields in data:
        grey = [_grey(p, quality) for p in shots]
        start = time.perf_counter()
        tracked = track(grey, gel.grid, gel.marker_px, gel.mm_per_px, gel.max_step_px,
                        gel.min_found)
        seconds += time.perf_counter() - start
        pictures += len(grey)
        found = np.isfinite(tracked.displacement[1:, ..., 0])
        errors.append(np.linalg.norm(tracked.displacement[1:] - fields, axis=-1)[found])
        lost += int((~found).sum())
        markers += found.size
        # where each marker truly is (px): the reference detection plus the true field
        truth = _reference_px(grey[0], gel)[None] + fields / gel.mm_per_px  # (S, H, W, 2)
        h, w = grey[0].shape
        margin = gel.marker_px
        visible = ((truth[..., 0] >= margin) & (truth[..., 0] <= w - 1 - margin)
                   & (truth[..., 1] >= margin) & (truth[..., 1] <= h - 1 - margin))
        in_view += int((~found & visible).sum())
    e = np.concatenate(errors)  # (N,) mm, per tracked marker
    px = e / gel.mm_per_px
    return {"markers": markers, "rms_px": float(np.sqrt(np.mean(px**2))),
            "p99_px": float(np.percentile(px, 99)), "max_px": float(px.max()),
            "rms_mm": float(np.sqrt(np.mean(e**2))), "lost_share": lost / markers,
            "lost_in_view_share": in_view / markers,
            "ms_per_picture": seconds / pictures * 1e3}


def _reference_px(grey: np.ndarray, gel: GelImageConfig) -> np.ndarray:
    """The reference frame's markers (H, W, 2) px, as the tracker orders them."""
    return order_grid(detect(grey, gel.marker_px), gel.grid)


def main() -> None:
    """Command line: track each encoding's pictures, print (and with --json write) the errors."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    gel = GelImageConfig()
    data = episodes(args.episodes, args.seed)
    figures: dict[str, Any] = {"machine": machine(), "episodes": args.episodes,
                               "seed": args.seed, "pads": len(data)}
    print(f"machine: {figures['machine']}")
    print(f"{args.episodes} episodes (tiny plan, seed {args.seed}), {len(data)} pad sequences")
    for label, quality in (("raw", None), ("jpeg90", 90), ("jpeg75", 75)):
        f = figures[label] = measure(data, quality, gel)
        print(f"{label:7s} RMS {f['rms_px']:.3f} px ({f['rms_mm'] * 1e3:.1f} um), p99 "
              f"{f['p99_px']:.2f} px, max {f['max_px']:.2f} px, lost {f['lost_share']:.1%} "
              f"of {f['markers']} markers ({f['lost_in_view_share']:.1%} while in view), "
              f"{f['ms_per_picture']:.1f} ms per picture")
    if args.json:
        write_json(args.json, figures)


if __name__ == "__main__":
    run_main(main)
