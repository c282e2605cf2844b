"""Content digests of a store version's files, written into ``dataset.json``, checked on open.

Every file of a version folder but ``dataset.json`` itself has an entry in ``dataset.json``'s
``files``: its size, its SHA-256 and, for a frames chunk, the SHA-256 of each row group (the
bytes of its column chunks, so that a damaged chunk names the episodes it damaged). The
writer computes them when the version is complete (:func:`describe_files`);
:func:`check_version` compares a version folder against them (on every
:func:`store.reader.open_store`), and :func:`store.reader.verify_store` checks every version
of a store (``unic verify``). Unchanged chunks are hard links shared by several versions: an outside
edit of one is found in, and named for, every version that lists it. What is and is not
detected: docs/store.md, "Damage".
"""

from __future__ import annotations

import concurrent.futures as cf
import errno
import functools
import hashlib
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["FILES_KEY", "Damage", "check_version", "describe_files", "file_sha256",
           "row_group_digests"]

FILES_KEY = "files"
"""Key of ``dataset.json`` holding the digests (absent in versions written before them)."""
_THREADS = 4
_BLOCK = 1 << 20


@dataclass(frozen=True)
class Damage:
    """A file of a version that is not as its ``dataset.json`` says: the version folder, the
    file (relative to it), the problem and the episodes it holds that are affected."""

    folder: Path
    file: str
    problem: str
    episodes: tuple[str, ...] = ()

    @property
    def message(self) -> str:
        """One line naming the file, the problem and the affected episodes."""
        shown = ", ".join(repr(e) for e in self.episodes[:5])
        more = f" and {len(self.episodes) - 5} more" if len(self.episodes) > 5 else ""
        held = f" (episodes {shown}{more})" if self.episodes else ""
        return f"{self.folder / self.file}: {self.problem}{held}"


def file_sha256(path: Path) -> str:
    """The file's SHA-256; a file that is not regular (a FIFO, a device) is an
    :class:`OSError`, never read (opened without blocking, checked once open)."""
    digest = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        while block := fh.read(_BLOCK):
            digest.update(block)
    return digest.hexdigest()


def row_group_digests(path: Path) -> list[str]:
    """SHA-256 of each row group of the Parquet file ``path``: the bytes of its column chunks
    (dictionary and data pages), in column order, as the footer places them."""
    meta = pq.ParquetFile(path).metadata
    out = []
    with path.open("rb") as fh:
        for g in range(meta.num_row_groups):
            digest = hashlib.sha256()
            group = meta.row_group(g)
            for c in range(group.num_columns):
                col = group.column(c)
                starts = [o for o in (col.dictionary_page_offset, col.data_page_offset)
                          if o is not None and o > 0]
                fh.seek(min(starts))
                digest.update(fh.read(col.total_compressed_size))
            out.append(digest.hexdigest())
    return out


def _entry(folder: Path, name: str) -> dict[str, Any]:
    path = folder / name
    entry: dict[str, Any] = {"bytes": path.stat().st_size, "sha256": file_sha256(path)}
    if name.startswith("frames/"):
        entry["row_groups"] = row_group_digests(path)
    return entry


def describe_files(folder: Path) -> dict[str, dict[str, Any]]:
    """The ``files`` entry of ``dataset.json`` for the (complete) version ``folder``: per file
    relative to it (``dataset.json`` excluded), its size, SHA-256 and, for frames chunks, the
    row groups' SHA-256."""
    names = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                   if p.is_file() and p.name != "dataset.json")
    with cf.ThreadPoolExecutor(_THREADS) as pool:  # hashlib releases the GIL
        return dict(zip(names, pool.map(lambda n: _entry(folder, n), names), strict=True))


_Index = Callable[[], pl.DataFrame | None]
"""The version's ``episodes.parquet`` (None: damaged or unreadable), read on first call."""


def _held(episodes: _Index, name: str, groups: list[int] | None = None) -> tuple[str, ...]:
    """Episodes of ``episodes`` stored in chunk ``name`` (in row groups ``groups``: all)."""
    table = episodes()
    if table is None or "chunk" not in table.columns:
        return ()
    part = table.filter(pl.col("chunk") == name)
    if groups is not None:
        part = part.filter(pl.col("row_group").is_in(groups))
    return tuple(part["episode_id"].to_list())


def _check_file(folder: Path, name: str, want: Mapping[str, Any],
                episodes: _Index) -> Damage | None:
    path = folder / name
    try:
        size = path.stat().st_size
        if size != want["bytes"]:
            return Damage(folder, name, f"{size} bytes, dataset.json says {want['bytes']} "
                          "(truncated or changed)", _held(episodes, name))
        if file_sha256(path) == want["sha256"]:
            return None
    except FileNotFoundError:
        return Damage(folder, name, "missing", _held(episodes, name))
    except OSError as exc:
        return Damage(folder, name, f"unreadable ({exc.strerror or exc})", _held(episodes, name))
    return Damage(folder, name, "content differs from its digest in dataset.json",
                  _damaged_groups(path, name, want, episodes))


def _damaged_groups(path: Path, name: str, want: Mapping[str, Any],
                    episodes: _Index) -> tuple[str, ...]:
    """The episodes whose row groups of a damaged chunk differ from their digests (all of
    the chunk's when its footer is what changed)."""
    stored = want.get("row_groups")
    if stored is None:
        return _held(episodes, name)
    try:
        found = row_group_digests(path)
    except (OSError, pa.ArrowException, ValueError):
        return _held(episodes, name)  # the footer itself is damaged
    bad = [g for g, (a, b) in enumerate(zip(stored, found, strict=False)) if a != b]
    return _held(episodes, name, bad or None)


def check_version(folder: Path, meta: Mapping[str, Any]) -> list[Damage]:
    """The files of version ``folder`` that are not as ``meta`` (its ``dataset.json``) says:
    missing, of another size, or of another content, each with the episodes it affects
    (named from ``episodes.parquet`` when that file is intact). Empty for a version written
    before digests (no ``files``)."""
    files = meta.get(FILES_KEY)
    if not isinstance(files, dict):
        return []
    index = "episodes.parquet"
    damage = [d for d in [_check_file(folder, index, files[index], lambda: None)] if d] \
        if index in files else []

    @functools.cache  # read only to name the episodes of a damaged file: a healthy open
    def episodes() -> pl.DataFrame | None:  # reads it once, in Store
        if damage:
            return None
        try:
            return pl.read_parquet(folder / index)
        except (OSError, pl.exceptions.PolarsError):
            return None

    names = sorted(n for n in files if n != index)
    with cf.ThreadPoolExecutor(_THREADS) as pool:
        found = pool.map(lambda n: _check_file(folder, n, files[n], episodes), names)
        return damage + [d for d in found if d is not None]
