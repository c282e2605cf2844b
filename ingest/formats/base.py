"""The log-format seam (:mod:`ingest.formats`): what a log format is, and the table of them.

A :class:`LogFormat` says which paths it takes (a ``.mcap`` file, a rosbag2 folder, a ROS 1
``.bag``) and opens them as a :class:`Log`: the episode metadata it carries and its messages,
decoded, per topic, in log-time order, optionally within a time range (a session log cut into
episodes reads each range alone, through the log's index where it has one). Whatever the
container, decoders (:mod:`ingest.decoders`) see one normalised form: objects with attribute
access (``msg.header.stamp.sec``) whose byte arrays support the buffer protocol.

A new log format is one module under :mod:`ingest.formats` that calls :func:`register_format`
(imported by the package's ``__init__``) and its test; nothing else changes. Every fault of a
log is a one-line :class:`store.errors.DataError` naming it.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["FORMATS", "Log", "LogFormat", "LogMessage", "format_of", "normalise_type",
           "register_format"]


@dataclass(frozen=True)
class LogMessage:
    """One decoded message: its topic, type (``pkg/msg/Type``), log time (ns) and content."""

    topic: str
    msgtype: str
    log_ns: int
    msg: Any


class Log(abc.ABC):
    """An opened log (use as a context manager where the format keeps a file open).

    ``warnings`` collects one-line notes on the file found while reading it (an MCAP file
    whose messages no CRC covers)."""

    def __init__(self, path: Path):
        self.path = path
        self.warnings: list[str] = []

    def __enter__(self) -> Log:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def close(self) -> None:
        """Release the log's files."""

    @abc.abstractmethod
    def metadata(self) -> dict[str, str] | None:
        """The ``unic.episode`` metadata record, where the log has one (ask after reading its
        messages whole: an MCAP file's record is met on the way)."""

    @abc.abstractmethod
    def span(self) -> tuple[int, int] | None:
        """Log times (ns) of the first and last message, where the log's index says."""

    @abc.abstractmethod
    def messages(self, topics: Collection[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        """The decoded messages of ``topics`` in log-time order, those logged within
        [``start_ns``, ``end_ns``] when given."""


@dataclass(frozen=True)
class LogFormat:
    """One kind of log: ``matches(path)`` says whether a path is one (``folder`` formats are
    directories), ``open(path)`` reads it."""

    kind: str
    description: str
    folder: bool
    matches: Callable[[Path], bool]
    open: Callable[[Path], Log]


FORMATS: dict[str, LogFormat] = {}
"""Kind -> format, in registration order (the order discovery tries them in)."""


def register_format(fmt: LogFormat) -> LogFormat:
    """Add ``fmt`` to :data:`FORMATS`; a kind already taken is a ``ValueError``."""
    if fmt.kind in FORMATS:
        raise ValueError(f"a log format {fmt.kind!r} is already registered")
    FORMATS[fmt.kind] = fmt
    return fmt


def format_of(path: Path) -> LogFormat | None:
    """The registered format that takes ``path``, or None (import :mod:`ingest.formats` for
    the built-in ones)."""
    for fmt in FORMATS.values():
        if fmt.folder == path.is_dir() and fmt.matches(path):
            return fmt
    return None


def normalise_type(name: str) -> str:
    """``pkg/Type`` (ROS 1 style, some exporters) -> ``pkg/msg/Type``."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name
