"""The contact annotation sidecar: what a person clicks in the 3-D view after recording.

``<stem>.contacts.json`` lies beside ``<stem>.mcap``. Points are in the point cloud's own frame
(the camera optical frame), in metres. With a static camera the contact is annotated once per
episode (``mode = "static"``, ``points``); with a moving camera once per frame (``mode =
"per_frame"``, ``frames``, each keyed by the header stamp of the point cloud it was clicked on).
``N = 0`` points means no contact. The labels (object, object set, contact kind and surface) are
set by the annotator; the simulated rig fills every field from its exact ground truth.

Provenance: ``annotator`` says who made the points, ``source`` how (``manual``: picked or typed
by a person, checked against the cloud at ingest; ``geometry``: a simulator's exact ground
truth, which may lie on occluded surfaces and is exempt from that check), ``suggested_by``
the model run whose suggestion was shown, and ``suggested`` (static mode, one flag per point)
which points were accepted from it unedited. ``cloud_stamp_ns`` (static mode) is the header
stamp of the cloud the points were picked on.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from store.atomic import write_json_atomic
from store.contract import ANNOTATION_FORMAT, ANNOTATION_SUFFIX, LOG_SUFFIXES, check_labels
from store.errors import DataError
from store.meta import json_depth
from store.modalities import REFERENCE, role

__all__ = ["MAX_COORDINATE_M", "MAX_DEPTH", "MAX_POINTS", "MAX_SIDECAR_BYTES", "SIM_ANNOTATOR",
           "SOURCES",
           "ContactAnnotation", "parse_annotation", "read_annotation", "recording_stem",
           "sidecar_path", "write_annotation"]

SIM_ANNOTATOR = "unic-sim-rig (exact ground truth)"
"""The simulated rig's ``annotator``: a sidecar of it written before ``source`` existed is
``geometry``, as the rig's sidecars say since."""

SOURCES = ("manual", "geometry")
"""How a sidecar's points were made: by a person (checked on the cloud at ingest) or from a
simulator's exact geometry (exempt from that check)."""
MAX_SIDECAR_BYTES = 64 << 20
MAX_DEPTH = 8
"""JSON nesting a sidecar may have (it needs 5: document, frames, frame, points, point)."""
MAX_POINTS = 10_000
"""Annotated points per episode or frame."""
MAX_COORDINATE_M = 1000.0
MAX_TEXT = 1000
_FIELDS = {"format", "episode_id", "recording", "frame_id", "unit", "annotator", "source",
           "suggested_by", "object", "object_set", "contact_kind", "contact_surface", "mode",
           "points", "cloud_stamp_ns", "suggested", "frames"}


@dataclass
class ContactAnnotation:
    """Annotated contact points of one episode, in the camera frame (metres)."""

    episode_id: str
    object: str
    object_set: str
    contact_kind: str
    contact_surface: str
    points: np.ndarray | None = None  # (N, 3) float, static mode
    frames: dict[int, np.ndarray] = field(default_factory=dict)  # stamp ns -> (N, 3), per frame
    recording: str = ""
    annotator: str = "unknown"
    frame_id: str = role(REFERENCE).frame_id
    source: str = "manual"  # one of SOURCES
    suggested_by: str | None = None  # the model run whose suggestion was shown
    suggested: list[bool] = field(default_factory=list)  # static: per point, accepted as is
    cloud_stamp_ns: int | None = None  # static: stamp of the cloud the points were picked on

    @property
    def mode(self) -> str:
        """``"static"`` (one set per episode) or ``"per_frame"``."""
        return "static" if self.points is not None else "per_frame"

    def points_at(self, stamp_ns: int) -> np.ndarray | None:
        """The annotated points that apply to the cloud stamped ``stamp_ns``, (N, 3)."""
        return self.points if self.points is not None else self.frames.get(stamp_ns)


def recording_stem(recording: str | Path) -> str:
    """Name of a recording file ``x.mcap`` / ``x.bag`` or rosbag2 folder ``x/``: ``x`` (the
    episode id when the recording carries none)."""
    name = Path(recording).name
    suffix = Path(name).suffix
    return name.removesuffix(suffix) if suffix in LOG_SUFFIXES else name


def sidecar_path(recording: str | Path) -> Path:
    """Sidecar of a recording file ``x.mcap`` / ``x.bag`` or rosbag2 folder ``x/``:
    ``x.contacts.json``."""
    return Path(recording).with_name(recording_stem(recording) + ANNOTATION_SUFFIX)


def write_annotation(path: str | Path, ann: ContactAnnotation) -> None:
    """Write ``ann`` as a sidecar JSON file, atomically."""
    doc: dict[str, object] = {
        "format": ANNOTATION_FORMAT,
        "episode_id": ann.episode_id,
        "recording": ann.recording,
        "frame_id": ann.frame_id,
        "unit": "m",
        "annotator": ann.annotator,
        "source": ann.source,
        "object": ann.object,
        "object_set": ann.object_set,
        "contact_kind": ann.contact_kind,
        "contact_surface": ann.contact_surface,
        "mode": ann.mode,
    }
    if ann.suggested_by is not None:
        doc["suggested_by"] = ann.suggested_by
    if ann.points is not None:
        doc["points"] = _round(ann.points)
        if ann.suggested:
            doc["suggested"] = list(ann.suggested)
        if ann.cloud_stamp_ns is not None:
            doc["cloud_stamp_ns"] = int(ann.cloud_stamp_ns)
    else:
        doc["frames"] = [{"stamp_ns": int(s), "points": _round(p)} for s, p in ann.frames.items()]
    write_json_atomic(path, doc)


def read_annotation(path: str | Path) -> ContactAnnotation:
    """Read and validate a sidecar; any defect is a one-line :class:`DataError` naming it.

    Validation is strict and lives here only (:func:`parse_annotation`): no type coercion,
    every number finite as float32, stamps integers, limits on size and nesting.
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_SIDECAR_BYTES:
            raise ValueError(f"larger than {MAX_SIDECAR_BYTES >> 20} MiB")
        return parse_annotation(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: annotation file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read the annotation ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    except ValueError as exc:  # json.JSONDecodeError included
        raise DataError(f"{path}: {exc}") from None


def parse_annotation(text: str) -> ContactAnnotation:
    """The sidecar JSON ``text`` as an annotation; a defect is a one-line ``ValueError``."""
    doc = _load_json(text)
    if not isinstance(doc, dict):
        raise ValueError(f"not a JSON object but a {type(doc).__name__}")
    unknown = sorted(set(doc) - _FIELDS)
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r} (fields: {', '.join(sorted(_FIELDS))})")
    for key in ("format", "episode_id", "object", "object_set", "contact_kind",
                "contact_surface", "mode"):
        if key not in doc:
            raise ValueError(f"annotation lacks the field {key!r}")
    if doc["format"] != ANNOTATION_FORMAT:
        raise ValueError(f"format is {doc['format']!r}, expected {ANNOTATION_FORMAT!r}")
    if doc.get("unit", "m") != "m":
        raise ValueError(f"unit is {doc['unit']!r}, expected 'm'")
    text_of = functools.partial(_text, doc)
    check_labels(text_of("object_set"), text_of("contact_kind"), text_of("contact_surface"))
    legacy = "geometry" if doc.get("annotator") == SIM_ANNOTATOR else "manual"  # no source yet
    source = text_of("source", legacy)
    if source not in SOURCES:
        raise ValueError(f"source {source!r} is not one of {SOURCES}")
    ann = ContactAnnotation(
        episode_id=text_of("episode_id"), object=text_of("object"),
        object_set=doc["object_set"], contact_kind=doc["contact_kind"],
        contact_surface=doc["contact_surface"], recording=text_of("recording", "", empty=True),
        annotator=text_of("annotator", "unknown"),
        frame_id=text_of("frame_id", role(REFERENCE).frame_id), source=source,
        suggested_by=None if doc.get("suggested_by") is None else text_of("suggested_by"))
    mode = text_of("mode")
    if mode == "static":
        _static(doc, ann)
    elif mode == "per_frame":
        _per_frame(doc, ann)
    else:
        raise ValueError(f"mode {mode!r} is neither 'static' nor 'per_frame'")
    return ann


def _static(doc: dict[str, Any], ann: ContactAnnotation) -> None:
    for key in ("frames",):
        if key in doc:
            raise ValueError(f"field {key!r} belongs to mode 'per_frame', not 'static'")
    if "points" not in doc:
        raise ValueError("annotation lacks the field 'points'")
    ann.points = _points(doc["points"], "points")
    if doc.get("cloud_stamp_ns") is not None:
        ann.cloud_stamp_ns = _stamp(doc["cloud_stamp_ns"], "cloud_stamp_ns")
    if "suggested" in doc:
        flags = doc["suggested"]
        if not isinstance(flags, list) or not all(isinstance(f, bool) for f in flags):
            raise ValueError("suggested must be a list of true/false, one per point")
        if len(flags) != len(ann.points):
            raise ValueError(f"suggested has {len(flags)} entries for {len(ann.points)} points")
        ann.suggested = list(flags)


def _per_frame(doc: dict[str, Any], ann: ContactAnnotation) -> None:
    for key in ("points", "cloud_stamp_ns", "suggested"):
        if key in doc:
            raise ValueError(f"field {key!r} belongs to mode 'static', not 'per_frame'")
    frames = doc.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ValueError("frames must be a non-empty list of {stamp_ns, points} objects")
    for k, entry in enumerate(frames):
        where = f"frames[{k}]"
        if not isinstance(entry, dict) or set(entry) != {"stamp_ns", "points"}:
            raise ValueError(f"{where} must be an object with exactly stamp_ns and points")
        stamp = _stamp(entry["stamp_ns"], f"{where}.stamp_ns")
        if stamp in ann.frames:
            raise ValueError(f"{where}.stamp_ns {stamp} repeats an earlier frame's stamp")
        ann.frames[stamp] = _points(entry["points"], f"{where}.points")


def _load_json(text: str) -> Any:
    """``json.loads`` with the nesting depth checked first (no ``RecursionError``), no
    NaN/Infinity literals and no integer of more than 20 digits (no ``OverflowError``)."""
    if json_depth(text) > MAX_DEPTH:
        raise ValueError(f"JSON nested deeper than {MAX_DEPTH} levels")

    def reject(name: str) -> None:
        raise ValueError(f"not valid JSON ({name} is not a JSON number)")

    def integer(digits: str) -> int:
        if len(digits.lstrip("-")) > 20:
            raise ValueError(f"integer {digits[:12]}... out of range")
        return int(digits)

    try:
        return json.loads(text, parse_constant=reject, parse_int=integer)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not valid JSON ({exc})") from None


def _text(doc: dict[str, Any], key: str, default: str | None = None,
          empty: bool = False) -> str:
    """The string field ``key`` (``default`` when absent), never coerced from another type."""
    if key not in doc and default is not None:
        return default
    value = doc[key]
    if not isinstance(value, str):
        raise ValueError(f"{key} must be a string, got {_kind(value)} {value!r:.40}")
    if not value.strip() and not empty:
        raise ValueError(f"{key} must not be empty")
    if len(value) > MAX_TEXT:
        raise ValueError(f"{key} is longer than {MAX_TEXT} characters")
    return value


def _stamp(value: object, where: str) -> int:
    """A header stamp: a JSON integer in [1, 2**63 - 1] ns (a float would lose digits)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{where} must be an integer number of ns, got {_kind(value)} "
                         f"{value!r:.40}")
    if not 0 < value < 2**63:
        raise ValueError(f"{where} {value} is not a positive int64 stamp (0 means unset)")
    return value


def _points(value: object, where: str) -> np.ndarray:
    """A JSON list of ``[x, y, z]`` number triples (``[]``: none) as an (N, 3) array, each
    coordinate finite as float32 and within :data:`MAX_COORDINATE_M`."""
    if not isinstance(value, list) or len(value) > MAX_POINTS:
        raise ValueError(f"{where} must be a list of at most {MAX_POINTS} [x, y, z] triples")
    for k, p in enumerate(value):
        if not isinstance(p, list) or len(p) != 3:
            raise ValueError(f"{where}[{k}] must be an [x, y, z] triple, got {p!r:.40}")
        for c in p:
            if isinstance(c, bool) or not isinstance(c, int | float):
                raise ValueError(f"{where}[{k}] holds {_kind(c)} {c!r:.40}, not a number")
    pts = np.array(value, dtype=np.float64).reshape(-1, 3)  # ints have <= 20 digits
    with np.errstate(over="ignore"):
        bad = ~np.isfinite(pts.astype(np.float32)) | (np.abs(pts) > MAX_COORDINATE_M)
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"{where}[{k}] {value[k]} is not finite as float32 or lies beyond "
                         f"{MAX_COORDINATE_M:g} m")
    return pts


def _kind(value: object) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "an object", type(None): "null"}.get(type(value), "a value")


def _round(points: np.ndarray) -> list[list[float]]:
    # Sub-micrometre digits are noise; rounding keeps the files small and diffable.
    return np.round(np.asarray(points, dtype=np.float64).reshape(-1, 3), 6).tolist()
