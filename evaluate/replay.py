"""Rerun replays of an evaluated episode: predicted versus true affordance, frame by frame.

One ``.rrd`` per episode, with a default blueprint: on the left the cloud coloured by the
predicted affordance above the cloud coloured by the true affordance, each with its contact
patch (predicted: points above the model's ``patch_threshold``, as scoring and inference
decide; true: points of positive label) and the annotated points; on the right the wrench as arrows
in the sensor frame, force and torque as two plots, both gels' marker fields as 2-D arrows,
and the per-frame metrics. Timelines: ``frame`` (index in the episode) and ``sensor_time``
(the cloud's header stamp).

Each frame has its view coordinates (:func:`view_coordinates`: the camera's optical frame is
x right, y down, z forward, so the cloud is shown the right way up), every point keeps its
affordance value beside its colour (an ``affordance`` component, shown on hover), and where
the store has the TCP pose in the camera frame the gripper is placed in the cloud view with
the F/T sensor where the rig mounts it (:attr:`EpisodeReplay.ft_mount`), its wrench drawn there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from matplotlib import colormaps

from store.atomic import atomic_file
from store.contract import FT_MOUNT, Mount
from store.modalities import REFERENCE, role

__all__ = ["EpisodeReplay", "log_affordance", "view_coordinates", "write_replay"]

TACTILE_GAIN = 5.0
"""Marker arrows are drawn this many times their length (displacements are a fraction of a mm)."""
FORCE_SCALE = 0.01
"""Metres of arrow per newton in the wrench view."""
_AXES = ("x", "y", "z")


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
    wrench: np.ndarray | None  # (F, 6) N, N*m; NaN where missing; None: the rig has none
    tactile: np.ndarray | None  # (F, 2, H, W, 2) mm; NaN where missing; None: no gels
    metrics: dict[str, np.ndarray]  # name -> (F,), NaN where undefined
    tcp_pose: np.ndarray | None = None  # (F, 7) TCP in the camera frame (m, x y z w); NaN missing
    ft_mount: Mount = FT_MOUNT  # the F/T sensor in the TCP frame (the store's ingest config)
    patch_threshold: float = 0.0  # the predicted patch: affordance above it (the model's)


def view_coordinates(frame_id: str) -> rr.ViewCoordinates:
    """The axes of a ROS frame: optical frames (``*_optical_frame``) x right, y down, z forward
    (RDF); the tool and F/T sensor frames (``ft_sensor``, ``tool*``) z along the approach, down
    at a top grasp (FRD); other frames REP 103's x forward, y left, z up (FLU)."""
    if frame_id.endswith("optical_frame"):
        return rr.ViewCoordinates.RDF
    if frame_id.startswith(("ft_sensor", "tool")):
        return rr.ViewCoordinates.FRD
    return rr.ViewCoordinates.FLU


def _colors(affordance: np.ndarray) -> np.ndarray:
    """RGB (M, 3) uint8 of affordance values in [-1, 1] (blue = no contact, red = contact)."""
    rgba = colormaps["coolwarm"]((np.clip(affordance, -1, 1) + 1) / 2)
    return (rgba[:, :3] * 255).astype(np.uint8)


def log_affordance(rec: rr.RecordingStream, entity: str, points: np.ndarray,
                   affordance: np.ndarray) -> None:
    """The cloud (M, 3) coloured by ``affordance`` (M,), each point's value kept with it as
    the ``affordance`` component (hovering a point shows it)."""
    rec.log(entity, rr.Points3D(points, colors=_colors(affordance), radii=0.002),
            rr.AnyValues(affordance=np.asarray(affordance, np.float32)))


def _blueprint(with_tcp: bool) -> rrb.Blueprint:
    clouds = rrb.Vertical(rrb.Spatial3DView(origin="/predicted", name="predicted affordance"),
                          rrb.Spatial3DView(origin="/true", name="true affordance"))
    gels = rrb.Horizontal(rrb.Spatial2DView(origin="/tactile/left", name="left gel"),
                          rrb.Spatial2DView(origin="/tactile/right", name="right gel"))
    wrench = rrb.Spatial3DView(origin="/predicted/tcp/sensor" if with_tcp else "/wrench/arrows",
                               name="wrench (sensor frame)")
    signals = rrb.Vertical(
        wrench,
        rrb.TimeSeriesView(origin="/wrench/force", name="force (N)"),
        rrb.TimeSeriesView(origin="/wrench/torque", name="torque (N·m)"),
        gels,
        rrb.TimeSeriesView(origin="/metrics", name="per-frame metrics"),
    )
    return rrb.Blueprint(rrb.Horizontal(clouds, signals, column_shares=[3, 2]),
                         collapse_panels=True)


def _log_cloud(rec: rr.RecordingStream, root: str, points: np.ndarray, affordance: np.ndarray,
               annotation: np.ndarray, threshold: float) -> None:
    """The cloud coloured by ``affordance``, its patch (above ``threshold``), the annotation."""
    log_affordance(rec, f"{root}/cloud", points, affordance)
    patch = points[affordance > threshold]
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


def _log_wrench(rec: rr.RecordingStream, arrows: str, wrench: np.ndarray) -> None:
    if not np.isfinite(wrench).all():
        rec.log(arrows, rr.Clear(recursive=True))
        return
    force, torque = wrench[:3], wrench[3:]
    rec.log(f"{arrows}/force", rr.Arrows3D(vectors=[force * FORCE_SCALE],
                                           colors=[[230, 120, 20]]))
    rec.log(f"{arrows}/torque", rr.Arrows3D(vectors=[torque * FORCE_SCALE * 10],
                                            colors=[[60, 120, 230]]))
    for axis, f, t in zip(_AXES, force, torque, strict=True):
        rec.log(f"/wrench/force/{axis}", rr.Scalars(float(f)))
        rec.log(f"/wrench/torque/{axis}", rr.Scalars(float(t)))


def _log_tcp(rec: rr.RecordingStream, pose: np.ndarray) -> None:
    """The TCP (and the sensor below the wrist) placed in the camera frame, with axes."""
    if not np.isfinite(pose).all():
        rec.log("/predicted/tcp", rr.Clear(recursive=False))
        return
    rec.log("/predicted/tcp", rr.Transform3D(translation=pose[:3], quaternion=pose[3:]),
            rr.TransformAxes3D(0.05))


def _static(rec: rr.RecordingStream, replay: EpisodeReplay, tcp: bool) -> None:
    """What does not change over the episode: the description, frames, series names."""
    rec.log("/info", rr.TextDocument(
        f"episode {replay.episode_id}, method {replay.method}, all modalities"), static=True)
    for root in ("/predicted", "/true"):
        rec.log(root, view_coordinates(role(REFERENCE).frame_id), static=True)
    if tcp:
        mount = replay.ft_mount
        rec.log("/predicted/tcp/sensor", rr.Transform3D(translation=mount.translation,
                                                        quaternion=mount.rotation),
                view_coordinates(role("wrench").frame_id), static=True)
    else:
        rec.log("/wrench/arrows", view_coordinates(role("wrench").frame_id), static=True)
    for kind, unit in (("force", "N"), ("torque", "N·m")):
        for axis in _AXES:
            rec.log(f"/wrench/{kind}/{axis}", rr.SeriesLines(names=f"{kind} {axis} ({unit})"),
                    static=True)


def write_replay(path: str | Path, replay: EpisodeReplay) -> Path:
    """Write ``replay`` to ``path`` (an ``.rrd`` file), atomically; returns the path."""
    path = Path(path)
    rec = rr.RecordingStream("unic", recording_id=f"{replay.method}-{replay.episode_id}")
    tcp = replay.tcp_pose is not None and np.isfinite(replay.tcp_pose).all(1).any()
    with atomic_file(path) as tmp:
        rec.save(tmp, default_blueprint=_blueprint(tcp))
        _static(rec, replay, tcp)
        for i in range(len(replay.time_ns)):
            rec.set_time("frame", sequence=i)
            rec.set_time("sensor_time", timestamp=np.datetime64(int(replay.time_ns[i]), "ns"))
            _log_cloud(rec, "/predicted", replay.points[i], replay.predicted[i],
                       replay.annotation[i], replay.patch_threshold)
            _log_cloud(rec, "/true", replay.points[i], replay.truth[i], replay.annotation[i],
                       0.0)  # the labels' patch: positive label (unic.labels)
            if tcp:
                _log_tcp(rec, replay.tcp_pose[i])
            if replay.wrench is not None:
                _log_wrench(rec, "/predicted/tcp/sensor/wrench" if tcp else
                            "/wrench/arrows/wrench", replay.wrench[i])
            if replay.tactile is not None:
                _log_tactile(rec, replay.tactile[i])
            for name, values in replay.metrics.items():
                if np.isfinite(values[i]):
                    rec.log(f"/metrics/{name}", rr.Scalars(float(values[i])))
        rec.flush()
        rec.disconnect()
    return path
