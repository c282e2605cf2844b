"""Find the recordings and annotation sidecars among the inputs, and hash their content.

An input is a log any format of :mod:`ingest.formats` takes (a ``.mcap`` file, a rosbag2
folder, a ROS 1 ``.bag``), a ``.contacts.json`` sidecar, or a folder searched recursively for
them. Names starting with the platform's temporary prefix (half-written files) are passed
over; every other file that no format takes is listed (``Inputs.skipped``), never dropped
silently. The sidecar beside a recording given on its own is picked up with it.

A log with an episode manifest beside it (``<stem>.episodes.csv`` or ``.episodes.toml``) is a
session log: each manifest row is one episode, the log's messages within its log-time range
(``episode_id, start_ns, end_ns`` and optionally ``annotation``, a sidecar path relative to
the manifest).

Walking never leaves the input tree and never loops: a link leading out of the folder given
is not followed (a fault naming it), a folder reached a second time (a link to a folder
already walked, a link to itself) is passed over, and only regular files are read: a FIFO, a
device or a socket with a log's name is a fault naming it, never opened (opening a FIFO
blocks; ``/dev/zero`` never ends).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import hashlib
import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ingest.formats import format_of
from record.annotation import recording_stem, sidecar_path
from store.atomic import TMP_PREFIX
from store.contract import ANNOTATION_SUFFIX
from store.digests import file_sha256
from store.errors import ConfigError, DataError

__all__ = ["MANIFEST_SUFFIXES", "Cut", "Inputs", "Source", "discover", "hash_files",
           "unreadable"]

MANIFEST_SUFFIXES = (".episodes.csv", ".episodes.toml")


@dataclass(frozen=True)
class Cut:
    """One episode of a session log: its id and log-time range [start_ns, end_ns]."""

    episode_id: str
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class Source:
    """One recording: a log (``kind``: its format) or one episode ``cut`` of a session log."""

    path: Path
    kind: str
    cut: Cut | None = None

    def files(self) -> list[Path]:
        """The files whose bytes make up the log (a folder: every file in it)."""
        if not self.path.is_dir():
            return [self.path]
        return sorted(p for p in self.path.iterdir() if p.is_file()
                      and not p.name.startswith(TMP_PREFIX))

    @property
    def name(self) -> str:
        """How messages name it: the path, and the episode of a cut."""
        return str(self.path) if self.cut is None else f"{self.path} [{self.cut.episode_id}]"


@dataclass(frozen=True)
class Inputs:
    """What the inputs hold: recordings and sidecars, each once, in path order; files no
    format takes; and faults found while reading manifests (path, one-line message)."""

    sources: list[Source]
    sidecars: list[Path]
    skipped: list[Path] = field(default_factory=list)
    faults: list[tuple[Path, str]] = field(default_factory=list)


def discover(inputs: list[Path]) -> Inputs:
    """Recordings and sidecars among ``inputs``; a path that does not exist, or a file of
    another kind given by name, is a :class:`ConfigError` (a usage error)."""
    logs: dict[Path, Source] = {}
    sidecars: set[Path] = set()
    skipped: set[Path] = set()
    walk_faults: list[tuple[Path, str]] = []
    for given in inputs:
        if not given.exists():
            raise ConfigError(f"{given}: no such file or folder")
        # a folder resolved; a file's own name kept (a link named x.mcap to /dev/zero is
        # checked as what it leads to, under the name given)
        given = given.resolve() if given.is_dir() else given.parent.resolve() / given.name
        walk = _Walk(given)
        skipped |= walk.passed
        walk_faults += walk.faults
        sidecars |= walk.sidecars
        for s in walk.found:
            logs[s.path] = s
            if given == s.path and sidecar_path(s.path).is_file():
                sidecars.add(sidecar_path(s.path).resolve())
        if given.is_file() and given.name.endswith(ANNOTATION_SUFFIX):
            sidecars.add(given)
            skipped.discard(given)
        elif given.is_file() and not walk.found and not walk.faults:
            raise ConfigError(f"{given}: not a recording ({', '.join(_kinds())}) or a "
                              f"{ANNOTATION_SUFFIX} sidecar")
    sources, faults = [], list(walk_faults)
    for log in sorted(logs.values(), key=lambda s: str(s.path)):
        try:
            cuts, extra = _manifest(log.path)
        except DataError as exc:
            faults.append((log.path, str(exc)))
            continue
        sources += [log] if cuts is None else [Source(log.path, log.kind, c) for c in cuts]
        sidecars |= extra
    manifests = {m for s in logs for m in _manifests(s)}
    return Inputs(sources, sorted(sidecars), sorted(skipped - manifests - sidecars), faults)


def _kinds() -> list[str]:
    from ingest.formats import FORMATS

    return [f.description for f in FORMATS.values()]


class _Walk:
    """What the input ``root`` (resolved) holds: logs (``found``), sidecars, files no format
    takes (``passed``) and faults (a link out of the tree, a log name on a file that is not
    regular); every folder is entered once, links only within ``root``."""

    def __init__(self, root: Path):
        self.root = root
        self.found: list[Source] = []
        self.sidecars: set[Path] = set()
        self.passed: set[Path] = set()
        self.faults: list[tuple[Path, str]] = []
        self._seen: set[tuple[int, int]] = set()
        self._visit(root)

    def _visit(self, path: Path) -> None:
        fmt = format_of(path)
        if not path.exists():  # a dangling link: reading it fails, naming it
            if path.suffix == ".mcap":
                self.found.append(Source(path, "mcap"))
            else:
                self.passed.add(path)
            return
        st = path.stat()
        if fmt is not None and fmt.folder == stat.S_ISDIR(st.st_mode):
            if fmt.folder or self._regular(path, st):
                self.found.append(Source(path, fmt.kind))
        elif stat.S_ISDIR(st.st_mode):
            if (st.st_dev, st.st_ino) in self._seen:
                return  # a folder walked already (a link to it, a link loop)
            self._seen.add((st.st_dev, st.st_ino))
            for child in sorted(path.iterdir()):
                if not child.name.startswith(TMP_PREFIX) and self._inside(child):
                    self._visit(child)
        elif path.suffix == ".mcap" or path.name.endswith(ANNOTATION_SUFFIX):
            if self._regular(path, st):
                if path.suffix == ".mcap":
                    self.found.append(Source(path, "mcap"))
                elif path != self.root:
                    self.sidecars.add(path)
        else:
            self.passed.add(path)

    def _inside(self, child: Path) -> bool:
        """Whether ``child`` may be walked: not a link, or a link whose target lies in the
        input tree (a link out of it is a fault)."""
        if not child.is_symlink():
            return True
        target = child.resolve()
        if not target.exists() or target == self.root or self.root in target.parents:
            return True
        self.faults.append((child, f"{child}: a link out of the input folder {self.root} "
                                   f"(to {target}); not followed"))
        return False

    def _regular(self, path: Path, st: os.stat_result) -> bool:
        """Whether ``path`` is a regular file (else a fault: never opened)."""
        if stat.S_ISREG(st.st_mode):
            return True
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device"
                if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket"
                if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        self.faults.append((path, f"{path}: {kind}, not a regular file; not read"))
        return False


def _manifests(log: Path) -> list[Path]:
    return [log.with_name(recording_stem(log) + s) for s in MANIFEST_SUFFIXES]


def _manifest(log: Path) -> tuple[list[Cut] | None, set[Path]]:
    """The episodes of the manifest beside ``log`` (None: no manifest) and the sidecars it
    names; a malformed manifest is a :class:`DataError` naming it."""
    present = [m for m in _manifests(log) if m.is_file()]
    if not present:
        return None, set()
    path = present[0]
    try:
        if path.suffix == ".csv":
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
        else:
            rows = tomllib.loads(path.read_text()).get("episodes", [])
        cuts, sidecars = [], set()
        for i, row in enumerate(rows):
            cut = Cut(str(row["episode_id"]), int(row["start_ns"]), int(row["end_ns"]))
            if cut.end_ns <= cut.start_ns or cut.start_ns < 0:
                raise ValueError(f"episode {cut.episode_id!r} (row {i + 1}): end_ns must be "
                                 "after start_ns >= 0")
            cuts.append(cut)
            if row.get("annotation"):
                sidecars.add((path.parent / str(row["annotation"])).resolve())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: unreadable episode manifest ({exc})") from None
    except KeyError as exc:
        raise DataError(f"{path}: manifest row lacks {exc} (columns: episode_id, start_ns, "
                        "end_ns, annotation)") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"{path}: {exc}") from None
    ids = [c.episode_id for c in cuts]
    if len(set(ids)) != len(ids) or not cuts:
        raise DataError(f"{path}: the manifest lists no episode, or one id twice")
    return cuts, sidecars


def _sha256(paths: list[Path]) -> str:
    if len(paths) == 1:
        return file_sha256(paths[0])
    digest = hashlib.sha256()
    for p in paths:  # a bag: names and contents of its files, in name order
        digest.update(f"{p.name}\0{file_sha256(p)}\n".encode())
    return digest.hexdigest()


def unreadable(path: str | Path, exc: OSError) -> DataError:
    """The file-level fault of an input that cannot be read, naming the file."""
    return DataError(f"{exc.filename or path}: cannot read ({exc.strerror or exc})")


def _sha256_or_fault(paths: list[Path]) -> str | DataError:
    try:
        return _sha256(paths)
    except OSError as exc:
        return unreadable(paths[0], exc)  # an error implies a file was read


def hash_files(groups: list[list[Path]], threads: int) -> list[str | DataError]:
    """SHA-256 of each group of files (one file: its plain digest), in threads (hashlib
    releases the GIL); a group with an unreadable file gives its fault instead."""
    with cf.ThreadPoolExecutor(max(threads, 1)) as pool:
        return list(pool.map(_sha256_or_fault, groups))
