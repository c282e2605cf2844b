"""MCAP files (ROS 2 profile, CDR messages, ``ros2msg`` schemas), decoded by ``mcap_ros2``.

A whole-file read goes record by record with ``mcap``'s stream reader, chunk and data-section
CRCs validated, so damage is found wherever a CRC covers it; a file whose messages no CRC
covers (unchunked, or chunks written with CRC 0, and no data-section CRC: some recorders write
such files) gets a warning, since a flipped byte there may change values undetected; a time
range (a session log cut by a manifest) is read
through the file's chunk index with the seeking reader, which validates the chunks it reads.
Either way the file is streamed, never loaded whole: memory stays one chunk plus the messages
asked for.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from ingest.formats.base import Log, LogFormat, LogMessage, normalise_type, register_format
from store.contract import EPISODE_METADATA, MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING
from store.errors import DataError

__all__ = ["McapLog", "decode_message"]


@functools.lru_cache(maxsize=64)
def _decoder(msgtype: str, definition: bytes) -> Callable[[bytes], Any]:
    """The ``mcap_ros2`` decoder of a message definition, built once per process (building
    one parses the definition text: more than decoding a whole episode's pose messages)."""
    schema = Schema(id=1, name=msgtype, encoding=SCHEMA_ENCODING, data=definition)
    decoder = DecoderFactory().decoder_for(MESSAGE_ENCODING, schema)
    assert decoder is not None
    return decoder


def decode_message(path: Path, schema: Schema, channel: Channel, message: Message) -> LogMessage:
    """``message`` of ``channel`` decoded (its type name in ``pkg/msg/Type`` form); a foreign
    encoding or bytes that do not decode are a :class:`DataError` naming ``path``. Shared by
    the reader and ``unic live``'s follow mode, so that both read a file alike."""
    if channel.message_encoding != MESSAGE_ENCODING:
        raise DataError(f"{path}: topic {channel.topic} has message encoding "
                        f"{channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}")
    if schema.encoding != SCHEMA_ENCODING:
        raise DataError(f"{path}: topic {channel.topic} has schema encoding "
                        f"{schema.encoding!r}, expected {SCHEMA_ENCODING!r}")
    try:
        msg = _decoder(schema.name, schema.data)(message.data)
    except Exception as exc:  # the dynamic decoder raises whatever the bytes provoke
        raise DataError(f"{path}: a message on {channel.topic} does not decode as "
                        f"{schema.name} ({type(exc).__name__}: {exc})") from None
    return LogMessage(channel.topic, normalise_type(schema.name), message.log_time, msg)


class McapLog(Log):
    """One MCAP file."""

    def __init__(self, path: Path):
        super().__init__(path)
        self._file: IO[bytes] | None = None
        self._metadata: dict[str, str] | None = None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def _stream(self) -> IO[bytes]:
        if self._file is None:
            try:
                self._file = self.path.open("rb")
            except OSError as exc:
                raise DataError(f"{exc.filename or self.path}: cannot read "
                                f"({exc.strerror or exc})") from None
        self._file.seek(0)
        return self._file

    def metadata(self) -> dict[str, str] | None:
        return self._metadata  # read by the whole-file pass (a cut's episode is the manifest's)

    def span(self) -> tuple[int, int] | None:
        with _Faults(self.path):
            summary = SeekingReader(self._stream()).get_summary()
        stats = summary.statistics if summary is not None else None
        if stats is None or stats.message_count == 0:
            return None
        return stats.message_start_time, stats.message_end_time

    def messages(self, topics: Collection[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        wanted = set(topics)
        if self.path.stat().st_size == 0:
            raise DataError(f"{self.path}: empty file")
        if start_ns is None and end_ns is None:
            yield from self._whole(wanted)
        else:
            yield from self._range(wanted, start_ns, end_ns)

    def _records(self) -> Iterator[Any]:
        """Every record of the file, those of chunks included, CRCs validated; warns when no
        CRC covers some of its messages."""
        uncovered, data_crc = 0, 0
        for rec in StreamReader(self._stream(), validate_crcs=True, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                inner = breakup_chunk(rec, validate_crc=True)
                if rec.uncompressed_crc == 0:
                    uncovered += sum(isinstance(r, Message) for r in inner)
                yield from inner
                continue
            if isinstance(rec, Message):
                uncovered += 1
            elif isinstance(rec, DataEnd):
                data_crc = rec.data_section_crc
            yield rec
        if uncovered and data_crc == 0:
            self.warnings.append(f"{self.path}: {uncovered} messages are covered by no CRC "
                                 "(unchunked or CRC 0, no data-section CRC): damage to them "
                                 "cannot be detected")

    def _whole(self, wanted: set[str]) -> Iterator[LogMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with _Faults(self.path):
            for rec in self._records():
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise DataError(f"{self.path}: message on unknown channel "
                                        f"{rec.channel_id}")
                    if ch.topic in wanted:
                        yield decode_message(self.path, schemas[ch.schema_id], ch, rec)
                elif isinstance(rec, Header):
                    _check_profile(self.path, rec)
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    if rec.topic in wanted and rec.schema_id not in schemas:
                        raise DataError(f"{self.path}: topic {rec.topic} has no schema")
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata) and rec.name == EPISODE_METADATA:
                    self._metadata = dict(rec.metadata)

    def _range(self, wanted: set[str], start_ns: int | None,
               end_ns: int | None) -> Iterator[LogMessage]:
        with _Faults(self.path):
            reader = SeekingReader(self._stream(), validate_crcs=True)
            _check_profile(self.path, reader.get_header())
            for schema, ch, rec in reader.iter_messages(topics=sorted(wanted),
                                                         starting_at=start_ns,
                                                         ending_at=end_ns):
                if schema is None:
                    raise DataError(f"{self.path}: topic {ch.topic} has no schema")
                yield decode_message(self.path, schema, ch, rec)


def _check_profile(path: Path, header: Header) -> None:
    """Refuse a file whose MCAP profile is not the recording contract's (``ros2``), whichever
    way it is read."""
    if header.profile != PROFILE:
        raise DataError(f"{path}: MCAP profile is {header.profile!r}, expected {PROFILE!r}")


class _Faults:
    """Turn the ``mcap`` reader's errors into one-line :class:`DataError` naming the file."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> None:
        return None

    def __exit__(self, tp: type | None, exc: BaseException | None, tb: object) -> bool:
        if exc is None or isinstance(exc, DataError | GeneratorExit):
            return False
        path = self.path
        if isinstance(exc, InvalidMagic):
            raise DataError(f"{path}: not an MCAP file (bad magic bytes)") from None
        if isinstance(exc, EndOfFile | struct.error):
            raise DataError(f"{path}: truncated MCAP file (it ends inside a record)") from None
        if isinstance(exc, McapError | ValueError):  # CRC mismatch, bad compression, record
            raise DataError(f"{path}: corrupt MCAP file ({type(exc).__name__}: {exc})"
                            ) from None
        if isinstance(exc, OSError):
            raise DataError(f"{exc.filename or path}: cannot read ({exc.strerror or exc})"
                            ) from None
        if type(exc).__module__.split(".")[0] in ("zstandard", "lz4"):  # a damaged chunk
            raise DataError(f"{path}: corrupt MCAP chunk ({exc})") from None
        return False


register_format(LogFormat("mcap", "MCAP file (ROS 2 profile)", False,
                          lambda p: p.suffix == ".mcap", McapLog))
