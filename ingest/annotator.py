"""The annotation tool's ingest side: one frame's cloud of an episode, points to a checked
sidecar, and open3d's point picker.

An episode is any recording ingest reads (:func:`ingest.sources.discover`: MCAP files, rosbag2
folders, ROS 1 bags, episodes of a session log cut by its manifest), read with the same
topic-mapping config. Its cloud is shown cropped as ingest crops it (:func:`store.preprocess.crop`),
coloured where the PointCloud2 has an ``rgb`` / ``rgba`` field. Points become a sidecar through
:func:`record.annotation.write_annotation` only after the checks ingest will make
(:func:`ingest.annotate.check_annotation`), so a sidecar the tool writes always ingests.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ingest.annotate import check_annotation, probe
from ingest.config import IngestConfig
from ingest.decoders import Context, decoder
from ingest.episode import episode_identity, measure, message_stamps, transform_tree
from ingest.reader import Recording, read_recording
from ingest.sources import Source
from record.annotation import ContactAnnotation, sidecar_path, write_annotation
from store.contract import ANNOTATION_SUFFIX, check_labels
from store.errors import ConfigError, DataError
from store.modalities import REFERENCE
from store.preprocess import crop_mask

__all__ = ["CSV_COLUMNS", "EpisodeCloud", "LabelSet", "contact_kind_for", "load_cloud",
           "parse_points", "pick_points", "read_label_csv", "sidecar_of", "view_camera",
           "write_checked"]

CSV_COLUMNS = ("episode_id", "object", "object_set", "contact_kind", "contact_surface",
               "points")
"""Columns of ``unic annotate --csv`` (``points``: ``"x,y,z; x,y,z"`` in metres, empty for no
contact)."""


@dataclass(frozen=True)
class LabelSet:
    """The labels of one episode besides its points."""

    object: str
    object_set: str
    contact_kind: str
    contact_surface: str

    def __post_init__(self) -> None:
        check_labels(self.object_set, self.contact_kind, self.contact_surface)


@dataclass
class EpisodeCloud:
    """One frame of an episode as the annotator sees it: ``xyz`` (K, 3) float32, cropped as
    ingest crops it, in the cloud's ``frame_id``; ``rgb`` (K, 3) in [0, 1] or None;
    ``stamp_ns`` the cloud's header stamp; ``recording`` what ingest read; ``moving`` whether
    the recording's metadata says the camera moves (one set of points fits one frame only)."""

    source: Source
    episode_id: str
    frame: int
    stamp_ns: int
    frame_id: str
    xyz: np.ndarray
    rgb: np.ndarray | None
    recording: Recording
    moving: bool = False

    @property
    def sidecar(self) -> Path:
        """Where this episode's sidecar goes (:func:`sidecar_of`)."""
        return sidecar_of(self.source, self.episode_id)


def sidecar_of(source: Source, episode_id: str) -> Path:
    """The sidecar of a recording (``x.contacts.json`` beside ``x.mcap``), or of an episode
    cut from a session log (``<episode_id>.contacts.json`` beside the log)."""
    if source.cut is None:
        return sidecar_path(source.path)
    return source.path.with_name(episode_id + ANNOTATION_SUFFIX)


def load_cloud(source: Source, cfg: IngestConfig, frame: int = 0) -> EpisodeCloud:
    """Frame ``frame`` (in stamp order) of ``source``'s clouds, read as ingest reads it."""
    cut = source.cut
    rec = read_recording(source.path, source.kind, _points_only(cfg),
                         cut.start_ns if cut else None, cut.end_ns if cut else None, tf=True)
    messages = rec.messages[REFERENCE]
    stamps = message_stamps(messages, f"{source.name}: {cfg.topics[REFERENCE]}")
    order = np.argsort(stamps, kind="stable")
    if not 0 <= frame < len(order):
        raise DataError(f"{source.name}: frame {frame} asked for, the recording has "
                        f"{len(order)} clouds")
    msg = messages[int(order[frame])].msg
    decode = decoder(REFERENCE, rec.msgtypes[REFERENCE], cfg)
    assert decode is not None  # the reader checked the type
    try:
        columns = decode.fn(msg, Context(cfg, REFERENCE, rec.aux))
    except ValueError as exc:
        raise DataError(f"{source.name}: point cloud {frame}: {exc}") from None
    keep = crop_mask(columns, cfg.crop)
    xyz = np.stack([c[keep] for c in columns], axis=1).astype(np.float32)  # (K, 3)
    if not len(xyz):
        raise DataError(f"{source.name}: cloud {frame} has no point inside the crop box")
    rgb = _colours(msg)
    episode_id, info = episode_identity(rec, source.cut.episode_id if source.cut else None)
    return EpisodeCloud(source, episode_id, frame,
                        int(stamps[order[frame]]), str(msg.header.frame_id),
                        xyz, None if rgb is None else rgb[keep], rec,
                        info is not None and info.camera == "moving")


def _points_only(cfg: IngestConfig) -> IngestConfig:
    """``cfg`` reading the point clouds alone (the annotator needs nothing else)."""
    return replace(cfg, modalities=(REFERENCE,), required=(REFERENCE,), transforms={},
                   fields={k: v for k, v in cfg.fields.items() if k == REFERENCE},
                   sync=replace(cfg.sync, streams={}))


def _colours(msg: Any) -> np.ndarray | None:
    """(N, 3) colours in [0, 1] from a PointCloud2's packed ``rgb``/``rgba`` field, else None
    (a depth image, a cloud without colour)."""
    fields = {f.name: f for f in getattr(msg, "fields", [])}
    field = fields.get("rgb") or fields.get("rgba")
    if field is None or field.datatype not in (6, 7):  # uint32 or float32 packing
        return None
    order = ">" if msg.is_bigendian else "<"
    n, step = int(msg.width) * int(msg.height), int(msg.point_step)
    if int(msg.row_step) != int(msg.width) * step:
        return None  # padded rows: shown uncoloured rather than mis-coloured
    packed = np.frombuffer(bytes(msg.data), np.dtype({"names": ["c"], "formats": [order + "u4"],
                                                      "offsets": [field.offset],
                                                      "itemsize": step}), count=n)["c"]
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1)  # (N, 3)
    return rgb.astype(np.float64) / 255.0


def contact_kind_for(points: np.ndarray) -> str:
    """The contact kind a set of points suggests: none, point, line (2) or patch (3+)."""
    return ("none", "point", "line")[len(points)] if len(points) < 3 else "patch"


def parse_points(text: str, where: str = "--points") -> np.ndarray:
    """``"x,y,z; x,y,z"`` (metres; empty or ``none``: no contact) as (N, 3)."""
    text = text.strip()
    if text.lower() in ("", "none"):
        return np.zeros((0, 3))
    out = []
    for k, part in enumerate(text.split(";")):
        values = part.replace(",", " ").split()
        try:
            xyz = [float(v) for v in values]
        except ValueError:
            xyz = []
        if len(xyz) != 3 or not np.isfinite(xyz).all():
            raise ConfigError(f"{where}: point {k} {part.strip()!r} is not x,y,z in metres")
        out.append(xyz)
    return np.array(out, np.float64)


def read_label_csv(path: Path) -> dict[str, dict[str, str]]:
    """Rows of a ``--csv`` file by episode id (columns :data:`CSV_COLUMNS`)."""
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ConfigError(f"{path}: no column {missing[0]!r} (columns: "
                                  f"{', '.join(CSV_COLUMNS)})")
            rows: dict[str, dict[str, str]] = {}
            for line, row in enumerate(reader, start=2):
                eid = (row["episode_id"] or "").strip()
                if eid in rows:
                    raise ConfigError(f"{path}:{line}: episode {eid!r} appears twice")
                rows[eid] = {k: (v or "").strip() for k, v in row.items() if k}
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{path}: not a CSV file ({exc})") from None
    return rows


def write_checked(cloud: EpisodeCloud, points: np.ndarray, labels: LabelSet, cfg: IngestConfig,
                  annotator: str, suggested_by: str | None = None,
                  suggested: list[bool] | None = None) -> ContactAnnotation:
    """Write the sidecar of ``cloud``'s episode: ``points`` (N, 3) picked on it, after the
    checks ingest will make (a fault: one-line :class:`DataError`, nothing written)."""
    ann = ContactAnnotation(
        cloud.episode_id, labels.object, labels.object_set, labels.contact_kind,
        labels.contact_surface, points=np.asarray(points, np.float64).reshape(-1, 3),
        recording=cloud.source.path.name, annotator=annotator, frame_id=cloud.frame_id,
        source="manual", suggested_by=suggested_by, suggested=list(suggested or []),
        cloud_stamp_ns=cloud.stamp_ns)
    measured = measure(cloud.recording, cfg, probe(ann), transform_tree(cloud.recording, cfg))
    check_annotation(ann, measured, str(cloud.sidecar), cfg)
    write_annotation(cloud.sidecar, ann)
    return ann


def view_camera(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The picker's view: the recording camera's own viewpoint (extrinsic identity, the cloud
    is in its optical frame), a 60 degree horizontal field of view. Returns the intrinsic
    matrix K (3, 3) and the extrinsic (4, 4); pixel (u, v) of a point p is K p / p_z."""
    f = 0.5 * width / np.tan(np.radians(30))
    k = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]])
    return k, np.eye(4)


def pick_points(cloud: EpisodeCloud, highlight: np.ndarray | None = None,
                size: tuple[int, int] = (1024, 768)) -> np.ndarray:
    """Open open3d's point picker on ``cloud`` (shift+left click picks, shift+right click
    undoes, q closes); ``highlight`` (K,) bool marks candidate points in red. Returns the
    indices of the picked points in ``cloud.xyz``, in picking order."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.xyz.astype(np.float64)))
    colours = (cloud.rgb if cloud.rgb is not None
               else np.tile([0.35, 0.45, 0.6], (len(cloud.xyz), 1))).copy()
    if highlight is not None:
        colours[highlight] = [0.9, 0.1, 0.1]
    pcd.colors = o3d.utility.Vector3dVector(colours)
    vis = o3d.visualization.VisualizerWithEditing()
    title = f"unic annotate: {cloud.episode_id} (shift+click picks, shift+right undoes, q ends)"
    if not vis.create_window(title, width=size[0], height=size[1], left=0, top=0):
        raise DataError("cannot open the point picker's window (no display? use --points "
                        "or --csv)")
    vis.add_geometry(pcd)
    k, extrinsic = view_camera(*size)
    params = o3d.camera.PinholeCameraParameters()
    params.intrinsic = o3d.camera.PinholeCameraIntrinsic(size[0], size[1], k[0, 0], k[1, 1],
                                                         k[0, 2], k[1, 2])
    params.extrinsic = extrinsic
    vis.get_view_control().convert_from_pinhole_camera_parameters(params, allow_arbitrary=True)
    vis.run()  # returns when the window is closed; no poll loop (it crashes under Mesa)
    vis.destroy_window()
    return np.asarray(vis.get_picked_points(), np.int64)  # read after destroy_window
