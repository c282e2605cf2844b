"""Join an episode's annotation sidecar to its frames, and its labels to its metadata.

Static annotations apply to every frame. Per-frame annotations are keyed by the header stamp
of the cloud they were clicked on: a frame takes the entry with its own stamp, else the nearest
entry within the synchronisation tolerance; a frame with neither is dropped (it has no label)
and counted as ``unannotated_frames``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest.episode import EpisodeResult
from ingest.sync import nearest
from record.annotation import ContactAnnotation
from store.errors import DataError
from store.tables import EpisodeFrames

__all__ = ["Labels", "join_annotation", "labels"]


@dataclass(frozen=True)
class Labels:
    """What ``episodes.parquet`` says about an episode besides its frames and quality."""

    object: str
    object_set: str
    contact_kind: str
    contact_surface: str
    camera: str
    rig: str | None
    seed: int | None


def labels(result: EpisodeResult, ann: ContactAnnotation) -> Labels:
    """Labels from the sidecar (the annotator's word); camera, rig and seed from the
    ``unic.episode`` metadata, else the camera from the annotation mode and no rig or seed."""
    info = result.info
    camera = info.camera if info else ("moving" if ann.mode == "per_frame" else "static")
    return Labels(ann.object, ann.object_set, ann.contact_kind, ann.contact_surface, camera,
                  info.rig if info else None, info.seed if info else None)


def join_annotation(result: EpisodeResult, ann: ContactAnnotation, sidecar: str,
                    tolerance_ns: int) -> tuple[EpisodeFrames, int]:
    """The frames with their contact points (camera frame, m) and how many were dropped for
    want of an annotation."""
    frames = result.frames
    if ann.points is not None:
        frames.contact_points = [ann.points.astype(np.float32)] * len(frames)
        return frames, 0
    keys = np.array(sorted(ann.frames), np.int64)
    if len(keys) == 0:
        raise DataError(f"{sidecar}: per-frame annotation has no frames")
    index, _, keep = nearest(frames.time_ns, keys, tolerance_ns)  # (F,) each
    if not keep.any():
        raise DataError(f"{sidecar}: per-frame annotation matches none of the "
                        f"{len(frames)} clouds of {result.source} by stamp")
    frames.contact_points = [ann.frames[int(keys[j])].astype(np.float32) for j in index]
    return frames.take(keep), int((~keep).sum())
