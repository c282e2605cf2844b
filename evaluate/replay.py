"""Rerun replays of an evaluated episode: predicted versus true affordance, frame by frame.

One ``.rrd`` per episode, with a default blueprint: on the left the cloud coloured by the
predicted affordance above the cloud coloured by the true affordance, each with its contact
patch (points with affordance > 0) and the annotated points; on the right the wrench as an
arrow and as time series, both gels' marker fields as 2-D arrows, and the per-frame metrics.
Timelines: ``frame`` (index in the episode) and ``sensor_time`` (the cloud's header stamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from matplotlib import colormaps

from store.atomic import atomic_file

__all__ = ["EpisodeReplay", "write_replay"]

TACTILE_GAIN = 5.0
"""Marker arrows are drawn this many times their length (displacements are a fraction of a mm)."""
FORCE_SCALE = 0.01
"""Metres of arrow per newton in the wrench view."""


@dataclass(frozen=True)
class EpisodeReplay:
    """What one replay shows; F frames of M points."""

    episode_id: str
    method: str
    time_ns: np.ndarray  # (F,)
    points: np.ndarray  # (F, M, 3) camera frame, m
    predicted: np.ndarray  # (F, M) affordance in [-1, 1]
    truth: np.ndarray  # (F, M) label affordance
    annotation: list[np.ndarray]  # F arrays (N, 3), annotated contact points
    wrench: np.ndarray  # (F, 6) N, N*m; NaN where missing
    tactile: np.ndarray  # (F, 2, H, W, 2) mm; NaN where missing
    metrics: dict[str, np.ndarray]  # name -> (F,), NaN where undefined


def _colors(affordance: np.ndarray) -> np.ndarray:
    """RGB (M, 3) uint8 of affordance values in [-1, 1] (blue = no contact, red = contact)."""
    rgba = colormaps["coolwarm"]((np.clip(affordance, -1, 1) + 1) / 2)
    return (rgba[:, :3] * 255).astype(np.uint8)


def _blueprint() -> rrb.Blueprint:
    clouds = rrb.Vertical(rrb.Spatial3DView(origin="/predicted", name="predicted affordance"),
                          rrb.Spatial3DView(origin="/true", name="true affordance"))
    gels = rrb.Horizontal(rrb.Spatial2DView(origin="/tactile/left", name="left gel"),
                          rrb.Spatial2DView(origin="/tactile/right", name="right gel"))
    signals = rrb.Vertical(
        rrb.Spatial3DView(origin="/wrench/arrows", name="wrench (sensor frame)"),
        rrb.TimeSeriesView(origin="/wrench/series", name="wrench"),
        gels,
        rrb.TimeSeriesView(origin="/metrics", name="per-frame metrics"),
    )
    return rrb.Blueprint(rrb.Horizontal(clouds, signals, column_shares=[3, 2]),
                         collapse_panels=True)


def _log_cloud(rec: rr.RecordingStream, root: str, points: np.ndarray, affordance: np.ndarray,
               annotation: np.ndarray) -> None:
    rec.log(f"{root}/cloud", rr.Points3D(points, colors=_colors(affordance), radii=0.002))
    patch = points[affordance > 0]
    rec.log(f"{root}/patch", rr.Points3D(patch, colors=[255, 40, 40], radii=0.004))
    rec.log(f"{root}/annotation", rr.Points3D(annotation, colors=[40, 220, 40], radii=0.005))


def _log_tactile(rec: rr.RecordingStream, fields: np.ndarray) -> None:
    h, w = fields.shape[1:3]
    y, x = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    origins = np.stack([x, y], -1).reshape(-1, 2).astype(np.float32)  # marker grid, pixels
    for side, field in zip(("left", "right"), fields, strict=True):
        if not np.isfinite(field).all():
            rec.log(f"/tactile/{side}", rr.Clear(recursive=False))
            continue
        rec.log(f"/tactile/{side}", rr.Arrows2D(origins=origins,
                                                vectors=field.reshape(-1, 2) * TACTILE_GAIN))


def _log_wrench(rec: rr.RecordingStream, wrench: np.ndarray) -> None:
    if not np.isfinite(wrench).all():
        rec.log("/wrench/arrows", rr.Clear(recursive=True))
        return
    force, torque = wrench[:3], wrench[3:]
    rec.log("/wrench/arrows/force", rr.Arrows3D(vectors=[force * FORCE_SCALE],
                                                colors=[[230, 120, 20]]))
    rec.log("/wrench/arrows/torque", rr.Arrows3D(vectors=[torque * FORCE_SCALE * 10],
                                                 colors=[[60, 120, 230]]))
    for name, value in zip(("fx", "fy", "fz", "tx", "ty", "tz"), wrench, strict=True):
        rec.log(f"/wrench/series/{name}", rr.Scalars(float(value)))


def write_replay(path: str | Path, replay: EpisodeReplay) -> Path:
    """Write ``replay`` to ``path`` (an ``.rrd`` file), atomically; returns the path."""
    path = Path(path)
    rec = rr.RecordingStream("unic", recording_id=f"{replay.method}-{replay.episode_id}")
    with atomic_file(path) as tmp:
        rec.save(tmp, default_blueprint=_blueprint())
        rec.log("/info", rr.TextDocument(
            f"episode {replay.episode_id}, method {replay.method}, all modalities"), static=True)
        for i in range(len(replay.time_ns)):
            rec.set_time("frame", sequence=i)
            rec.set_time("sensor_time", timestamp=np.datetime64(int(replay.time_ns[i]), "ns"))
            _log_cloud(rec, "/predicted", replay.points[i], replay.predicted[i],
                       replay.annotation[i])
            _log_cloud(rec, "/true", replay.points[i], replay.truth[i], replay.annotation[i])
            _log_wrench(rec, replay.wrench[i])
            _log_tactile(rec, replay.tactile[i])
            for name, values in replay.metrics.items():
                if np.isfinite(values[i]):
                    rec.log(f"/metrics/{name}", rr.Scalars(float(values[i])))
        rec.flush()
        rec.disconnect()
    return path
