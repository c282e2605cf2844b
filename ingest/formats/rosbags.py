"""rosbag2 folders (any storage rosbags reads, split files in order) and ROS 1 ``.bag`` files,
read with ``rosbags``' ``AnyReader``.

Messages are deserialised by rosbags' type store: from the definitions the bag carries, else
(Humble bags without message definitions) from the ROS 2 Humble types it knows. ROS 1 messages
come out in the ROS 2 layout (``header.stamp.sec`` / ``.nanosec``), so the decoders read them
like any other.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from ingest.formats.base import Log, LogFormat, LogMessage, normalise_type, register_format
from store.errors import DataError

__all__ = ["BagLog"]

ROSBAG2_METADATA = "metadata.yaml"


class BagLog(Log):
    """A rosbag2 folder or a ROS 1 bag (``what`` names it in errors)."""

    def __init__(self, path: Path, what: str):
        super().__init__(path)
        self.what = what
        self._reader: AnyReader | None = None

    def _open(self) -> AnyReader:
        if self._reader is None:
            try:
                reader = AnyReader([self.path],
                                   default_typestore=get_typestore(Stores.ROS2_HUMBLE))
                reader.open()
            except Exception as exc:  # rosbags raises its own errors and plain ones
                raise self._fault(exc) from None
            self._reader = reader
        return self._reader

    def _fault(self, exc: BaseException) -> DataError:
        return DataError(f"{self.path}: not a readable {self.what} ({type(exc).__name__}: "
                         f"{exc})")

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def metadata(self) -> dict[str, str] | None:
        return None  # bags carry no unic.episode record; the sidecar gives the labels

    def span(self) -> tuple[int, int] | None:
        reader = self._open()
        if not reader.message_count:
            return None
        return reader.start_time, reader.end_time - 1  # rosbags' end is exclusive

    def messages(self, topics: Collection[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        reader = self._open()
        wanted = [c for c in reader.connections if c.topic in set(topics)]
        if not wanted:  # an empty selection would mean "every connection" to rosbags
            return
        stop = None if end_ns is None else end_ns + 1  # rosbags' stop is exclusive
        try:
            for conn, log_ns, raw in reader.messages(connections=wanted, start=start_ns,
                                                     stop=stop):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    raise DataError(f"{self.path}: a message on {conn.topic} does not decode "
                                    f"as {conn.msgtype} ({type(exc).__name__}: {exc})"
                                    ) from None
                yield LogMessage(conn.topic, normalise_type(conn.msgtype), int(log_ns), msg)
        except DataError:
            raise
        except Exception as exc:
            raise self._fault(exc) from None


register_format(LogFormat("rosbag2", "rosbag2 folder (metadata.yaml)", True,
                          lambda p: (p / ROSBAG2_METADATA).is_file(),
                          lambda p: BagLog(p, "rosbag2 folder")))
register_format(LogFormat("ros1", "ROS 1 bag (.bag)", False, lambda p: p.suffix == ".bag",
                          lambda p: BagLog(p, "ROS 1 bag")))
