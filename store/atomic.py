"""Atomic file and folder publication: write under a temporary name, then rename.

A reader never sees a half-written file: until the rename the output has a hidden temporary
name in the same folder (same filesystem, so ``os.replace`` is atomic), and a crash leaves only
that temporary, which the next run ignores or removes.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import uuid
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["TMP_PREFIX", "atomic_file", "file_component", "publish", "temp_final",
           "temp_sibling", "write_json_atomic", "write_parquet_atomic", "write_text_atomic"]

TMP_PREFIX = ".tmp-"
"""Temporary outputs are hidden (this prefix) and end in ``.part``: no glob for the final
name matches them, and a later run may delete them."""


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def file_component(text: str, limit: int = 120) -> str:
    """``text`` (an episode id, a method name) as one safe file-name component.

    Kept as it is when it is made of letters, digits, ``_``, ``-`` and ``.`` (neither of the
    last two leading), at most ``limit`` characters; otherwise every other character becomes
    ``_``, leading dots and dashes and the length are cut, and the CRC-32 of the original is
    appended so that two ids never share a name: ``a/../b`` -> ``a_.._b-f2654e77``. Never
    ``..``, never a separator, never a leading ``-`` or ``.``.
    """
    plain = not _UNSAFE.search(text) and not text.startswith((".", "-"))
    if text and plain and len(text) <= limit:
        return text
    stem = _UNSAFE.sub("_", text).lstrip(".-")[: limit - 9] or "_"
    return f"{stem}-{zlib.crc32(text.encode()):08x}"


def temp_sibling(final: Path) -> Path:
    """A unique temporary name in ``final``'s folder (same filesystem, so rename is atomic)."""
    return final.with_name(f"{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{final.name}.part")


_TEMP = re.compile(rf"{re.escape(TMP_PREFIX)}[0-9a-f]{{8}}-(?P<final>.+)\.part")


def temp_final(temp: Path) -> str | None:
    """The final name a temporary of :func:`temp_sibling` stands for, or None where ``temp``
    is not one (a stranger's ``.tmp-*`` file keeps its own meaning)."""
    match = _TEMP.fullmatch(temp.name)
    return match["final"] if match else None


def publish(tmp: Path, final: Path) -> None:
    """Give the written temporary ``tmp`` its ``final`` name: fsync it, then rename it."""
    with tmp.open("rb") as fh:
        os.fsync(fh.fileno())
    tmp.replace(final)


@contextlib.contextmanager
def atomic_file(final: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``final``; on success fsync it and rename it to ``final``."""
    final = Path(final)
    tmp = temp_sibling(final)
    try:
        yield tmp
        publish(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(final: str | Path, text: str) -> None:
    """Write ``text`` to ``final`` atomically."""
    with atomic_file(final) as tmp:
        tmp.write_text(text)


def write_json_atomic(final: str | Path, data: Any) -> None:
    """Write ``data`` to ``final`` as JSON atomically, in the project's layout: indented by one
    space, with a final newline."""
    write_text_atomic(final, json.dumps(data, indent=1) + "\n")


def write_parquet_atomic(final: str | Path, table: Any) -> None:
    """Write the polars DataFrame ``table`` to the Parquet file ``final`` atomically."""
    with atomic_file(final) as tmp:
        table.write_parquet(tmp)
