"""Read one recording (any log format of :mod:`ingest.formats`) into messages per stream role.

The recording's format opens it; the mapped topics of the config's roles are read (within a
time range for an episode cut from a session log), with the auxiliary topics decoders may
need (a depth camera's ``CameraInfo``) and the TF topics where a role's pose comes from TF.
Every role's topic must carry a type its decoder takes; every contract violation is a
one-line :class:`store.errors.DataError` naming the recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ingest.config import IngestConfig
from ingest.decoders import decoder, decoders
from ingest.formats import FORMATS
from ingest.formats.base import Log, LogMessage
from store.errors import DataError

__all__ = ["Recording", "check_type", "read_recording"]


@dataclass
class Recording:
    """What ingest needs from one recording: episode metadata, messages per role, each role's
    message type (``pkg/msg/Type``, what picks its decoder), and the auxiliary messages by
    topic (TF, camera intrinsics)."""

    path: Path
    metadata: dict[str, str] | None
    messages: dict[str, list[LogMessage]] = field(default_factory=dict)
    msgtypes: dict[str, str] = field(default_factory=dict)
    aux: dict[str, list[LogMessage]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # the log's notes on the file


def read_recording(path: Path, kind: str, cfg: IngestConfig, start_ns: int | None = None,
                   end_ns: int | None = None, tf: bool = False) -> Recording:
    """Read the mapped topics of the recording at ``path`` (``kind``: a format of
    :data:`ingest.formats.FORMATS`), those logged within [``start_ns``, ``end_ns``] if given;
    the TF topics too where a role's pose comes from TF, or with ``tf``."""
    roles = cfg.role_of()
    aux = {cfg.depth.camera_info} | (set(cfg.tf_topics) if cfg.transforms or tf else set())
    rec = Recording(path, None, {r: [] for r in cfg.roles}, {}, {t: [] for t in aux})
    with FORMATS[kind].open(path) as log:
        if start_ns is not None and end_ns is not None:
            _check_range(log, start_ns, end_ns)
        for m in log.messages(set(roles) | aux, start_ns, end_ns):
            role = roles.get(m.topic)
            if role is not None:
                if role not in rec.msgtypes:
                    check_type(path, cfg, role, m.topic, m.msgtype)
                    rec.msgtypes[role] = m.msgtype
                rec.messages[role].append(m)
            if m.topic in aux:
                rec.aux[m.topic].append(m)
        if start_ns is not None:  # a cut: what was latched before it still holds
            _latched(log, rec, cfg, start_ns)
        # a cut's episode is the manifest's: the log's own record (one per file) is not read
        rec.metadata = log.metadata() if start_ns is None else None
        rec.warnings = list(log.warnings)
    for role in cfg.required_roles:
        if role in cfg.transforms:
            continue
        if not rec.messages[role]:
            raise DataError(f"{path}: no messages on required topic {cfg.topics[role]} "
                            f"({role})")
    return rec


def _check_range(log: Log, start_ns: int, end_ns: int) -> None:
    span = log.span()
    if span is not None and (end_ns < span[0] or start_ns > span[1]):
        raise DataError(f"{log.path}: the range lies outside the log's messages (log time "
                        f"{span[0]} to {span[1]} ns)")


def _latched(log: Log, rec: Recording, cfg: IngestConfig, start_ns: int) -> None:
    """An episode cut from a session log sees the static transforms and the camera's
    intrinsics published before its range (latched topics, often sent once at start): every
    ``/tf_static`` message before it, and the last ``CameraInfo`` before it if it has none."""
    if cfg.tf_topics[1] in rec.aux:
        static = cfg.tf_topics[1]
        rec.aux[static] = list(log.messages({static}, None, start_ns - 1)) + rec.aux[static]
    info = cfg.depth.camera_info
    if not rec.aux[info]:
        *_, last = [None, *log.messages({info}, None, start_ns - 1)]
        rec.aux[info] = [last] if last is not None else []


def check_type(path: Path, cfg: IngestConfig, role: str, topic: str, msgtype: str) -> None:
    """Refuse ``msgtype`` on ``topic`` where ``role`` has no decoder for it (a field path in
    ``cfg`` takes any type): one :class:`DataError` naming the file and the types expected."""
    if decoder(role, msgtype, cfg) is None:
        known = " or ".join(repr(t) for t in decoders(role)) or "none"
        raise DataError(f"{path}: topic {topic} ({role}) carries {msgtype!r}, expected "
                        f"{known}")
