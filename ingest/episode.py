"""One recording to synchronised, cropped and sampled frames (the work of one pool task).

The result carries everything but the annotation, which the parent process joins (it knows
every sidecar). Frame-level faults are repaired or nulled here and counted:

- a sample with NaN or infinite values (or a zero quaternion) is discarded before
  synchronisation (``nan_repaired``), a TF transform too (a pose read from TF counts those
  of its chain); the frame takes the nearest valid sample in tolerance;
- messages out of stamp order are put back in order, repeated stamps dropped
  (``out_of_order``);
- a cloud with fewer than ``sampling.min_points`` points in the crop gives no frame
  (``dropped_frames``, with the gaps in the cloud stamps);
- a cloud with fewer than M points in the crop is resampled (``points_resampled``).

The per-frame counts (missing samples, resampled frames) are taken by the parent after the
annotation join, which may drop frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ingest.annotate import Measured, Probe
from ingest.config import IngestConfig
from ingest.decoders import QUATERNIONS, Context, decoder, role_value, stamp_ns
from ingest.formats.base import LogMessage
from ingest.reader import Recording, read_recording
from ingest.sync import effective_stamps, gaps, measured_rate, resample, stamp_order
from ingest.tf import TF_TYPE, TransformTree, same_frame
from record.annotation import recording_stem
from store.contract import EpisodeInfo
from store.errors import DataError
from store.modalities import REFERENCE
from store.preprocess import crop, frame_rng, sample
from store.tables import EpisodeFrames

__all__ = ["MAX_STAMP_NS", "RATE_WARNING", "EpisodeResult", "episode_identity", "measure",
           "message_stamps", "process_recording", "synced_columns", "tf_values",
           "transform_tree"]

RATE_WARNING = 0.2
"""A stream whose measured rate differs from its configured one by more than this share is
reported (a wrong ``rate_hz`` silently mis-synchronises)."""


def synced_columns(cfg: IngestConfig) -> list[tuple[str, str]]:
    """(store column, stream role) of every column synchronised to the reference stream."""
    return [(c, r.name) for m in cfg.entries if m.name != REFERENCE
            for c, r in zip(m.columns, m.roles, strict=True)]


@dataclass
class EpisodeResult:
    """A recording's frames before the annotation join, and what was counted on the way.

    ``shapes`` holds the sample shape of each synchronised column the recording has data for;
    a column without data has no entry (and no ``frames.streams`` value: the store fills it).
    ``warnings`` are one-line notes for the summary (a stream's rate off its configured one).
    ``measured`` is the measurement of the sidecar's :class:`~ingest.annotate.Probe` (None
    when none was given for this episode).
    """

    source: str
    episode_id: str
    info: EpisodeInfo | None  # the unic.episode metadata, when the recording has it
    shapes: dict[str, tuple[int, ...]]
    frames: EpisodeFrames
    quality: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    measured: Measured | None = None


def process_recording(path: str, kind: str, cfg: IngestConfig, episode_id: str | None = None,
                      start_ns: int | None = None, end_ns: int | None = None,
                      probe: Probe | None = None) -> EpisodeResult:
    """Read, decode, synchronise, crop and sample the recording at ``path`` (an episode of a
    session log: ``episode_id`` and the time range [``start_ns``, ``end_ns``] of log time);
    measure ``probe`` (the sidecar's points) on its raw clouds if it is this episode's.

    Raises :class:`DataError` (one line naming the file) for a file-level fault.
    """
    rec = read_recording(Path(path), kind, cfg, start_ns, end_ns, tf=probe is not None)
    episode_id, info = episode_identity(rec, episode_id)
    frames, quality = _cloud_frames(rec, episode_id, cfg)
    shapes: dict[str, tuple[int, ...]] = {}
    warnings: list[str] = list(rec.warnings)
    nan = 0
    tree = transform_tree(rec, cfg)
    for column, role in synced_columns(cfg):
        policy, tolerance, window, rate = cfg.sync.policy(role)
        if role in cfg.transforms:
            values, ok, bad = _from_tf(rec, cfg, role, tree, frames.time_ns, tolerance)
            nan += bad
            skew = np.zeros(len(frames), np.int64)  # looked up at the cloud stamps themselves
        else:
            notes: list[str] = []
            stamps, raw, bad = _samples(rec, role, cfg, notes)
            warnings += [f"{path}: {cfg.topics[role]} ({role}): {n}" for n in notes]
            nan += bad
            if bad and raw is not None and decoder(role, rec.msgtypes[role], cfg).sequence:
                warnings.append(f"{path}: {cfg.topics[role]} ({role}): markers lost in {bad} "
                                f"of {bad + len(raw)} gel images (those samples discarded)")
            order, late = stamp_order(stamps)
            quality["out_of_order"] += late
            measured = measured_rate(stamps[order])
            if measured is not None and abs(measured / rate - 1) > RATE_WARNING:
                warnings.append(f"{path}: {cfg.topics[role]} ({role}) runs at {measured:.1f} "
                                f"Hz, configured {rate:g} Hz (sync.streams.{role}.rate_hz)")
            values = None
            if raw is not None:
                values, skew, ok = resample(frames.time_ns, stamps[order], raw[order], policy,
                                            tolerance, window, QUATERNIONS.get(role))
                if role in cfg.required_roles and len(raw) and not ok.any():
                    raise DataError(f"{path}: {cfg.topics[role]} ({role}): no sample within "
                                    f"{tolerance / 1e6:g} ms of any cloud stamp (the stream's "
                                    "clock disagrees with the camera's)")
            else:
                skew, ok = np.zeros(len(frames), np.int64), np.zeros(len(frames), bool)
        if values is not None:
            shapes[column] = values.shape[1:]
            frames.streams[column] = values
        frames.present[column] = ok
        frames.skew_ns[column] = np.where(ok, skew, 0)
    quality["nan_repaired"] = nan
    measured = measure(rec, cfg, probe, tree) if probe and probe.episode_id == episode_id \
        else None
    return EpisodeResult(path, episode_id, info, shapes, frames, quality, warnings, measured)


def measure(rec: Recording, cfg: IngestConfig, probe: Probe,
            tree: TransformTree | None) -> Measured:
    """Where ``probe``'s points lie: the cloud each set applies to (its stamp within the sync
    tolerance; a set without a stamp: the first cloud), the points in the cloud's frame (via
    TF when the sidecar's frame differs) and, for a person's points, their distance (m) to
    the nearest valid point of that raw cloud."""
    messages = rec.messages[REFERENCE]
    decode = decoder(REFERENCE, rec.msgtypes[REFERENCE], cfg)
    assert decode is not None  # the reader checked the type
    stamps = message_stamps(messages, f"{rec.path}: {cfg.topics[REFERENCE]}")  # (C,)
    first = int(np.argmin(stamps))
    out = Measured(str(messages[first].msg.header.frame_id))
    ctx = Context(cfg, REFERENCE, rec.aux)
    for stamp, points in probe.sets:
        i = first if stamp is None else int(np.argmin(np.abs(stamps - stamp)))
        if stamp is not None and abs(int(stamps[i]) - stamp) > cfg.sync.tolerance_ns:
            out.sets.append((None, None, None))
            continue
        moved = _to_frame(points, probe.frame_id, out.cloud_frame, tree, int(stamps[i]),
                          cfg.sync.tolerance_ns)
        dist = None
        if probe.on_cloud and moved is not None:
            xyz = np.stack([np.asarray(c, np.float64) for c in decode.fn(messages[i].msg, ctx)],
                           axis=1)  # (N, 3)
            xyz = xyz[np.isfinite(xyz).all(axis=1) & (xyz != 0).any(axis=1)]
            dist = cKDTree(xyz).query(moved)[0] if len(xyz) else np.full(len(moved), np.inf)
        out.sets.append((int(stamps[i]), moved, dist))
    return out


def _to_frame(points: np.ndarray, frame: str, cloud_frame: str, tree: TransformTree | None,
              stamp: int, tolerance_ns: int) -> np.ndarray | None:
    """``points`` (N, 3) of ``frame`` in ``cloud_frame`` at ``stamp``; None without a TF
    chain between them."""
    if same_frame(frame, cloud_frame):
        return points
    found = tree.lookup(cloud_frame, frame, np.array([stamp]), tolerance_ns) if tree else None
    if found is None or not found[2][0]:
        return None
    rotation, translation, _ = found
    return rotation[0].apply(points) + translation[0]


def episode_identity(rec: Recording, cut_id: str | None = None
                     ) -> tuple[str, EpisodeInfo | None]:
    """The episode's id and its ``unic.episode`` metadata: ``cut_id`` where a session log's
    manifest names the episode (a cut has no metadata of its own), else the metadata
    record's id, else the file's stem. An invalid record is a :class:`DataError` naming the
    file. Ingest's and the annotation tool's one reading."""
    if cut_id is not None:
        return cut_id, None
    if rec.metadata is None:
        return recording_stem(rec.path), None
    try:
        info = EpisodeInfo.from_metadata(rec.metadata)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{rec.path}: invalid unic.episode metadata ({exc})") from None
    return info.episode_id, info


_FOREIGN = (ValueError, AttributeError, TypeError, KeyError, IndexError)
"""What decoding a message whose bytes or schema text do not match its type raises (a field
the schema text lacks, a wrong value type, a short buffer): a fault of the file."""

MAX_STAMP_NS = 2**63 - 1
"""Stamps (header and log time, ns since the epoch) must lie in [0, MAX_STAMP_NS]."""
CLOCK_JUMP_NS = 60 * 10**9
"""Between two messages of a topic, in log order, a header stamp that moves by more than this
while the log time does not follow (by more than this too) is a clock jump: an NTP step, a
sensor re-synced, sim time restarted. Transport latency and its jitter, a stalled recorder
(whose log times then bunch up) and a sim clock at another real-time factor stay seconds
below it; a pause of the recording moves both clocks alike, and a junk log time with sound
header stamps is not the header's jump."""


def message_stamps(messages: list[LogMessage], where: str) -> np.ndarray:
    """The effective stamps (S,) int64 of ``messages``; a stamp outside [0, 2^63 - 1] ns
    (a negative header stamp, a log time of 2^64 - 1) is a :class:`DataError` naming
    ``where`` (the file and topic)."""
    try:
        header = [stamp_ns(m.msg) for m in messages]
        late = next((i for i, m in enumerate(messages)
                     if not 0 <= int(m.msg.header.stamp.nanosec) < 1_000_000_000), None)
    except _FOREIGN as exc:
        raise DataError(f"{where}: messages lack a header stamp; their schema text does not "
                        f"declare the type's fields ({type(exc).__name__}: {exc})") from None
    if late is not None:
        raise DataError(f"{where}: message {late} has header stamp nanosec "
                        f"{messages[late].msg.header.stamp.nanosec}, outside 0 to 999999999")
    log = [int(m.log_ns) for m in messages]
    for kind, values in (("header stamp", header), ("log time", log)):
        bad = next((i for i, v in enumerate(values) if not 0 <= v <= MAX_STAMP_NS), None)
        if bad is not None:
            raise DataError(f"{where}: message {bad} has {kind} {values[bad]} ns, outside "
                            f"0 to 2^63 - 1 ns")
    header_ns, log_ns = np.array(header, np.int64), np.array(log, np.int64)
    _check_clock(header_ns, log_ns, where)
    return effective_stamps(header_ns, log_ns)


def _check_clock(header: np.ndarray, log: np.ndarray, where: str) -> None:
    """A :class:`DataError` naming ``where`` if the header stamps (S,) jump against the log
    times (S,) between consecutive messages (zero stamps, which take the log time, skipped):
    which part of the recording has the right clock cannot be told, so the file fails."""
    stamped = np.flatnonzero(header)
    if len(stamped) < 2:
        return
    h, lg = header[stamped], log[stamped]
    step = np.diff(h).astype(np.float64)  # float: a difference of int64 differences may wrap
    bad = np.flatnonzero((np.abs(step) > CLOCK_JUMP_NS)
                         & (np.abs(step - np.diff(lg)) > CLOCK_JUMP_NS))
    if len(bad):
        i = int(bad[0])
        raise DataError(f"{where}: header stamps jump by {(h[i + 1] - h[i]) / 1e9:+.1f} s "
                        f"between messages {stamped[i]} and {stamped[i + 1]} while the log "
                        f"time advances {(lg[i + 1] - lg[i]) / 1e9:+.1f} s (a clock jump of "
                        f"more than {CLOCK_JUMP_NS // 10**9} s; one topic's stamps must "
                        "follow one clock)")


def transform_tree(rec: Recording, cfg: IngestConfig) -> TransformTree | None:
    """The recording's TF tree, where a role's pose comes from TF or TF was read for the
    annotation's frame."""
    if not cfg.transforms and not any(rec.aux.get(t) for t in cfg.tf_topics):
        return None
    tree = TransformTree()
    for topic, static in zip(cfg.tf_topics, (False, True), strict=True):
        for m in rec.aux.get(topic, []):
            if m.msgtype != TF_TYPE:
                raise DataError(f"{rec.path}: {topic} carries {m.msgtype!r}, expected "
                                f"{TF_TYPE!r}")
            tree.add(m.msg, static)
    return tree


def _from_tf(rec: Recording, cfg: IngestConfig, role: str, tree: TransformTree | None,
             stamps: np.ndarray, tolerance_ns: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The role's value at each cloud stamp from its TF chain, where it exists, and how many
    transforms of the chain were discarded as invalid."""
    assert tree is not None
    found = tf_values(tree, cfg, role, stamps, tolerance_ns)
    chain = cfg.transforms[role]
    if found is None:
        frames = ", ".join(sorted(tree.frames())) or "none"
        raise DataError(f"{rec.path}: no TF chain from {chain.parent!r} to {chain.child!r} on "
                        f"{' or '.join(cfg.tf_topics)} (frames: {frames})")
    return *found, tree.invalid(chain.parent, chain.child)


def tf_values(tree: TransformTree, cfg: IngestConfig, role: str, stamps: np.ndarray,
              tolerance_ns: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The value (F, 7 or 4) of ``role`` (``transforms.<role>``: a pose looked up along the
    TF tree) at ``stamps`` (F,) and where it exists; None where the tree does not connect the
    chain's frames. Ingest's and ``unic live``'s lookup."""
    chain = cfg.transforms[role]
    found = tree.lookup(chain.parent, chain.child, stamps, tolerance_ns)
    if found is None:
        return None
    rotation, translation, ok = found
    quats = rotation.as_quat() if len(stamps) else np.zeros((0, 4))
    values = np.stack([role_value(role, {"orientation": q, "position": t}, cfg)
                       for q, t in zip(quats, translation, strict=True)]) if len(stamps) else (
        np.zeros((0, 4), np.float32))
    return values.astype(np.float32), ok


def _cloud_frames(rec: Recording, episode_id: str,
                  cfg: IngestConfig) -> tuple[EpisodeFrames, dict[str, int]]:
    messages = rec.messages[REFERENCE]
    decode = decoder(REFERENCE, rec.msgtypes.get(REFERENCE, ""), cfg)
    stamps = message_stamps(messages, f"{rec.path}: {cfg.topics[REFERENCE]}")
    order, late = stamp_order(stamps)
    ctx = Context(cfg, REFERENCE, rec.aux)
    kept_stamps, clouds, in_crop, resampled = [], [], [], []
    for i in order:
        try:
            columns = decode.fn(messages[i].msg, ctx)  # type: ignore[union-attr]
        except _FOREIGN as exc:
            raise DataError(f"{rec.path}: point cloud {i}: {exc}") from None
        cropped = crop(columns, cfg.crop)
        if len(cropped) < cfg.sampling.min_points:
            continue
        points, flag = sample(cropped, cfg.sampling, frame_rng(cfg.sampling.seed, episode_id,
                                                               int(stamps[i])))
        kept_stamps.append(stamps[i])
        clouds.append(points)
        in_crop.append(len(cropped))
        resampled.append(flag)
    if not clouds:
        raise DataError(f"{rec.path}: no point cloud has {cfg.sampling.min_points} or more "
                        f"points inside the crop box")
    period = 1e9 / cfg.sync.rate_hz
    quality = {"dropped_frames": gaps(stamps[order], period) + len(order) - len(clouds),
               "out_of_order": late}
    frames = EpisodeFrames(episode_id=episode_id, time_ns=np.array(kept_stamps, np.int64),
                           points=np.stack(clouds),  # (F, M, 3)
                           points_in_crop=np.array(in_crop, np.int32),
                           points_resampled=np.array(resampled, bool))
    return frames, quality


def _samples(rec: Recording, role: str, cfg: IngestConfig,
             notes: list[str]) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Stamps (S,) and values (S, *shape) of the valid samples of ``role`` (values None when
    the role has no message), and how many samples were discarded for non-finite values (a
    zero quaternion, a lost marker); the decoder's remarks are added to ``notes``. Samples
    of another shape than the first are a file-level fault."""
    messages = rec.messages[role]
    if not messages:
        return np.zeros(0, np.int64), None, 0
    decode = decoder(role, rec.msgtypes[role], cfg)
    assert decode is not None  # the reader checked the type
    stamps = message_stamps(messages, f"{rec.path}: {cfg.topics[role]}")
    ctx = Context(cfg, role, rec.aux, notes)
    try:
        if decode.sequence:  # decoded as one sequence, in time order (a tracker's reference)
            order = np.argsort(stamps, kind="stable")
            decoded = decode.fn([messages[i].msg for i in order], ctx)  # (S, ...) time order
            samples = list(np.asarray(decoded, np.float32)[np.argsort(order)])  # log order
        else:
            samples = [np.asarray(decode.fn(m.msg, ctx), np.float32) for m in messages]
    except _FOREIGN as exc:
        raise DataError(f"{rec.path}: {cfg.topics[role]}: {exc}") from None
    shapes = sorted({np.shape(s) for s in samples})
    if len(shapes) > 1:
        found = ", ".join("x".join(map(str, s)) for s in shapes)
        raise DataError(f"{rec.path}: {cfg.topics[role]}: samples change shape within the "
                        f"recording ({found})")
    values = np.stack(samples).astype(np.float32)
    valid = np.isfinite(values).all(axis=tuple(range(1, values.ndim)))  # (S,)
    return stamps[valid], values[valid], int((~valid).sum())
