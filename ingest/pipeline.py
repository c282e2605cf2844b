"""``ingest``: recordings + sidecars -> a new version of the episode store.

1. Find recordings and sidecars, hash them (threads), read every sidecar.
2. Skip what the store already holds with the same content (recording and sidecar hashes);
   the ingest config's content part must equal the store's.
3. Process the rest in a process pool (:func:`ingest.episode.process_recording`), consume the
   results in path order (so the output does not depend on the number of workers), join the
   annotations and write each episode as one row group of a new chunk.
4. Hand the episodes to :class:`store.versions.VersionBuilder`, which keeps the previous
   version's other episodes, splits the new ones, computes the train-split statistics and
   publishes the version.

File-level faults are collected in the report; the other recordings are still ingested.
Each recording (and each sidecar) has one error boundary: an expected fault
(:class:`DataError`, an unreadable file) is one line naming the file; any other exception is
an unexpected one (a bug), one line naming the file too, counted apart (``report.unexpected``,
exit code 3), its traceback logged at INFO (the run's log file; the console under
``--verbose``). An episode's ``episodes.parquet`` row is checked against the schema when it is
added, so that a value the store cannot hold fails that file, not the publication. An
environment fault while writing (read-only store, full disk) ends the run with one line and
removes the unpublished version.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import ctypes
import ctypes.util
import hashlib
import itertools
import logging
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from ingest.annotate import Probe, check_annotation, join_annotation, labels, probe
from ingest.config import IngestConfig
from ingest.episode import EpisodeResult, process_recording
from ingest.report import Failure, IngestReport, Unexpected
from ingest.sources import Inputs, Source, discover, hash_files, unreadable
from ingest.spool import Spool, clear_spools
from record.annotation import ContactAnnotation, read_annotation, recording_stem, sidecar_path
from store.atomic import TMP_PREFIX
from store.config import to_dict
from store.errors import ConfigError, DataError
from store.modalities import REFERENCE
from store.reader import Store, open_store
from store.schema import SPLITS
from store.splits import subset_flags
from store.tables import EpisodeFrames, Layout
from store.versions import VersionBuilder
from store.writer import CURRENT, LOG, VERSIONS, write_lock

__all__ = ["Progress", "ingest"]

Progress = Callable[[int, int, int], None]
"""``progress(recordings done, recordings to process, frames so far)``."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Sidecar:
    path: Path
    sha256: str
    annotation: ContactAnnotation


def ingest(inputs: list[Path], store: Path, config: IngestConfig, seed: int = 0,
           workers: int = 0, progress: Progress | None = None) -> IngestReport:
    """Ingest the recordings and sidecars of ``inputs`` into the store at ``store``.

    ``seed`` seeds the split of the episodes added by this run (recorded per episode);
    ``workers`` processes decode in parallel (0: one per core, 1: in this process).
    Returns the report; ``report.failed`` lists file-level faults. Raises
    :class:`ConfigError` for unusable arguments (a missing input, inputs holding nothing to
    ingest, a folder that is not a store, a config whose content part differs from the
    store's, a negative seed).
    """
    start = time.perf_counter()
    if seed < 0:
        raise ConfigError(f"split seed must be >= 0, got {seed}")
    store = Path(store)
    _check_store_folder(store)
    found = discover([Path(p) for p in inputs])
    if not found.sources and not found.sidecars and not found.faults:
        raise ConfigError(f"{', '.join(str(p) for p in inputs)}: no recordings (.mcap files, "
                          "rosbag2 folders, ROS 1 bags) and no annotation sidecars to ingest")
    with _store_writes(store), write_lock(store):
        previous = open_store(store) if (store / CURRENT).exists() else None
        if previous is not None:
            _check_config(previous, config)
        run = _Run(store, config, seed, previous, len(found.sources))
        try:
            _run(run, found, workers, progress)
        except BaseException:
            run.abort()
            raise
    run.report.seconds = time.perf_counter() - start
    log.info("%s (%d failed, %d unexpected, %.1f s)", run.report.message,
             len(run.report.failed), len(run.report.unexpected), run.report.seconds)
    return run.report


def _run(run: _Run, found: Inputs, workers: int, progress: Progress | None) -> None:
    """The body of :func:`ingest`, under the writer lock: read, plan, process, publish."""
    run.report.skipped = [str(p) for p in found.skipped]
    for path, message in found.faults:
        run._fail(path, message)
    sidecars = run.read_sidecars(found.sidecars)
    todo = run.plan(found.sources, sidecars)
    log.info("%s: %d recordings and %d sidecars found, %d to process (version %s so far)",
             run.root, len(found.sources), len(found.sidecars), len(todo),
             run.previous.version if run.previous else "none")
    if progress:
        progress(0, len(todo), 0)
    for source, result in _process(todo, run.cfg, workers, run.prober(sidecars)):
        run.add(source, result, sidecars)
        if progress:
            progress(run.done, len(todo), run.report.frames_added)
    run.flush(sidecars)
    run.check_orphans(sidecars, found.sources)
    run.finish()


@contextlib.contextmanager
def _store_writes(store: Path) -> Iterator[None]:
    """Turn an environment fault while writing the store (read-only, full disk, no
    permission) into one :class:`DataError` line naming the store."""
    try:
        yield
    except OSError as exc:
        where = exc.filename or store
        raise DataError(f"{store}: cannot write the store ({where}: {exc.strerror or exc}); "
                        "it keeps its last complete version") from None


def _check_store_folder(store: Path) -> None:
    if store.exists() and not store.is_dir():
        raise ConfigError(f"{store}: exists and is not a store folder")
    entries = {p.name for p in store.iterdir() if not p.name.startswith(TMP_PREFIX)} - {
        ".lock", LOG} if store.is_dir() else set()
    if entries and VERSIONS not in entries:
        raise ConfigError(f"{store}: folder exists and is not a store (no {VERSIONS}/); "
                          "choose another store path")


def _check_config(previous: Store, config: IngestConfig) -> None:
    held = list(previous.layout.modalities)
    if list(config.modalities) != held:
        raise ConfigError(f"{previous.path}: store holds the modalities {held}, the config "
                          f"asks for {list(config.modalities)}; set 'modalities' to the "
                          "store's or ingest into a new store")
    differences = config.content_differences(previous.meta["ingest"]["content"])
    if differences:
        key, theirs, mine = differences[0]
        raise ConfigError(f"{previous.path}: store was ingested with another '{key}' "
                          f"config ({theirs} != {mine}); ingest into a new store")


class _BugError(Exception):
    """An :class:`Unexpected` met in the parent's own processing, carried to the boundary."""

    def __init__(self, fault: Unexpected):
        super().__init__(fault.message)
        self.fault = fault


_Outcome = EpisodeResult | DataError | Unexpected
"""What processing one recording gives: its frames, its expected fault or a bug."""


def _process(todo: list[Source], cfg: IngestConfig, workers: int,
             probe_of: Callable[[Source], Probe | None]
             ) -> Iterator[tuple[Source, _Outcome]]:
    """Process ``todo`` in a pool, each with the probe of its likely sidecar (``probe_of``,
    made when the recording is submitted); yields (source, outcome) in ``todo`` order."""
    workers = min(workers or os.cpu_count() or 1, len(todo))
    if workers <= 1:
        for s in todo:
            yield s, _attempt(s, cfg, probe_of(s))
        return
    # spawn, not fork: the parent may hold polars/arrow thread pools a forked child must not.
    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(workers, mp_context=context, initializer=_follow_parent,
                                initargs=(os.getpid(),)) as pool:
        # at most AHEAD results per worker wait for the parent: memory does not grow with todo
        pending = iter(todo)
        window = collections.deque((s, pool.submit(_attempt, s, cfg, probe_of(s)))
                                   for s in itertools.islice(pending, workers * _AHEAD))
        try:
            while window:
                s, fut = window.popleft()
                try:
                    outcome = fut.result()
                except Exception as exc:  # a worker lost (killed, out of memory)
                    outcome = unexpected(s.name, exc)
                for nxt in itertools.islice(pending, 1):
                    window.append((nxt, pool.submit(_attempt, nxt, cfg, probe_of(nxt))))
                yield s, outcome
        finally:
            for _, f in window:
                f.cancel()


_PARENT_POLL_S = 0.5
_AHEAD = 2  # results in flight per worker


def _follow_parent(parent: int) -> None:
    """Pool worker initialiser: end this worker when the ingest that started it is gone (a
    killed parent never shuts its pool down, and the workers would wait forever): Linux
    kills it with the parent (``PR_SET_PDEATHSIG``), and a watchdog thread ends it within
    half a second of being reparented anywhere."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the watchdog alone
    if os.getppid() != parent:  # gone already, before the signal was asked for
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="unic-parent-watch", daemon=True).start()


def _attempt(source: Source, cfg: IngestConfig, probe: Probe | None = None) -> _Outcome:
    """The processed recording, or its file-level fault (an unreadable file included), or
    the unexpected exception met (the error boundary of one recording, in the worker)."""
    cut = source.cut
    try:
        if cut is None:
            return process_recording(str(source.path), source.kind, cfg, probe=probe)
        return process_recording(str(source.path), source.kind, cfg, cut.episode_id,
                                 cut.start_ns, cut.end_ns, probe)
    except DataError as exc:
        if cut is None:
            return exc
        return DataError(f"{exc} (manifest episode {cut.episode_id!r}, log time "
                         f"{cut.start_ns} to {cut.end_ns} ns)")
    except OSError as exc:
        return unreadable(source.path, exc)
    except Exception as exc:  # every other exception is a bug, kept to this file
        return unexpected(source.name, exc)


def unexpected(name: str, exc: BaseException) -> Unexpected:
    """The :class:`Unexpected` fault of input ``name``: one line naming it and the exception,
    and the traceback (call in the ``except`` block)."""
    text = " ".join(str(exc).split())
    text = text if len(text) <= 200 else text[:197] + "..."
    return Unexpected(f"{name}: unexpected {type(exc).__name__} ({text}); a bug, not a bad "
                      "input: please report it (traceback in the log file)",
                      traceback.format_exc())


def _episode_row(result: EpisodeResult, frames: EpisodeFrames, unannotated: int,
                 side: _Sidecar, quality_columns: tuple[str, ...]) -> dict[str, Any]:
    """The ``episodes.parquet`` row of a joined episode (split, source and place aside)."""
    lab = labels(result, side.annotation)
    skews = [np.abs(v[p]).max() for c, v in frames.skew_ns.items()
             if (p := frames.present[c]).any()]
    quality = {**result.quality, "unannotated_frames": unannotated,
               "resampled_frames": int(frames.points_resampled.sum()),
               **{f"missing_{c}": int((~p).sum()) for c, p in frames.present.items()}}
    points = side.annotation.points
    return {"episode_id": result.episode_id, "annotation": str(side.path),
            "annotation_sha256": side.sha256, "frames": len(frames),
            "start_ns": int(frames.time_ns[0]), "end_ns": int(frames.time_ns[-1]), **vars(lab),
            "annotation_mode": side.annotation.mode,
            "annotation_points": None if points is None else points.tolist(),
            **subset_flags(lab.contact_kind, lab.contact_surface),
            **{q: int(quality[q]) for q in quality_columns},
            "max_skew_ms": float(max(skews)) / 1e6 if skews else None}


class _Run:
    """State of one ingest run: the previous version, what is kept, added and failed."""

    def __init__(self, root: Path, cfg: IngestConfig, seed: int, previous: Store | None,
                 recordings: int):
        self.root, self.cfg, self.seed, self.previous = root, cfg, seed, previous
        self.report = IngestReport(root, previous.version if previous else None, False,
                                   recordings)
        self.old = previous.episodes if previous is not None else None
        # The store's layout, once every column's shape is known: a new store takes a
        # data-shaped column's shape (the tactile grid) from the first recording that has it;
        # recordings without it wait (see flush).
        self.layout: Layout | None = previous.layout if previous is not None else None
        self.shapes: dict[str, tuple[int, ...]] = {REFERENCE: (cfg.sampling.points, 3)}
        self.unknown: dict[str, tuple[int, ...]] = {}  # column -> its contract shape
        for m in cfg.entries[1:]:
            for c in m.columns:
                (self.unknown if m.shape_from_data else self.shapes)[c] = m.sample_shape
        self.waiting: list[tuple[Source, EpisodeResult, int]] = []  # frames in the spool
        clear_spools(root)
        self.spool = Spool(root)
        self.claims: dict[str, str] = {}  # episode id -> the input that gives it in this run
        self.hashes: dict[Source, str] = {}
        self.failed_ids: set[str] = set()  # episodes whose recording was read, then failed
        self.builder: VersionBuilder | None = None
        self.done = 0

    # -- inputs -------------------------------------------------------------------------------

    def read_sidecars(self, paths: list[Path]) -> dict[str, _Sidecar]:
        """Every readable sidecar by episode id; unreadable or duplicate ones are failures."""
        out: dict[str, _Sidecar] = {}
        for path, sha in zip(paths, hash_files([[p] for p in paths], 4), strict=True):
            if isinstance(sha, DataError):
                self._fail(path, str(sha))
                continue
            try:
                ann = read_annotation(path)
            except DataError as exc:
                self._fail(path, str(exc))
                continue
            except Exception as exc:  # the boundary of one sidecar
                self._bug(path, unexpected(str(path), exc))
                continue
            if ann.episode_id in out:
                self._fail(path, f"{path}: second annotation of episode {ann.episode_id!r} "
                                 f"(first: {out[ann.episode_id].path})")
                continue
            out[ann.episode_id] = _Sidecar(path, sha, ann)
        return out

    def plan(self, sources: list[Source], sidecars: dict[str, _Sidecar]) -> list[Source]:
        """The recordings to process: all readable ones but those the store holds unchanged
        (each of which claims its episode id for this run)."""
        readable = self._hash(sources)
        if self.old is None:
            return readable
        by_hash = {r["source_sha256"]: r for r in self.old.iter_rows(named=True)}
        todo = []
        for s in readable:
            row = by_hash.get(self.hashes[s])
            side = sidecars.get(row["episode_id"]) if row else None
            if not row or (side is not None and side.sha256 != row["annotation_sha256"]):
                todo.append(s)
            elif row["episode_id"] in self.claims:  # a second copy of a stored recording
                self._fail(s.name, self._claimed(row["episode_id"], s.name))
            else:
                self.claims[row["episode_id"]] = s.name
                self.report.unchanged.append(row["episode_id"])
        return todo

    def _hash(self, sources: list[Source]) -> list[Source]:
        """Hash every recording into ``hashes`` (each log once; an episode of a session log:
        the log's digest with its range); the unreadable ones fail."""
        logs = list(dict.fromkeys(s.path for s in sources))
        digests = dict(zip(logs, hash_files([Source(p, "").files() for p in logs], 4),
                           strict=True))
        for log, sha in digests.items():
            if isinstance(sha, DataError):
                self._fail(log, str(sha))
        readable = []
        for s in sources:
            sha = digests[s.path]
            if isinstance(sha, DataError):
                if s.cut is not None:
                    self.failed_ids.add(s.cut.episode_id)  # its sidecar is no orphan
                continue
            if s.cut is not None:
                c = s.cut
                sha = hashlib.sha256(f"{sha}\0{c.episode_id}\0{c.start_ns}\0{c.end_ns}"
                                     .encode()).hexdigest()
            self.hashes[s] = sha
            readable.append(s)
        return readable

    @staticmethod
    def prober(sidecars: dict[str, _Sidecar]) -> Callable[[Source], Probe | None]:
        """``probe_of(source)``: the probe of the sidecar that likely annotates ``source`` (its
        manifest episode's, the one beside it, the one of its stem); the episode id proper is
        known only once the recording is read (:meth:`_checked` measures again if the guess
        was wrong)."""
        # indexed once: a scan of every sidecar per recording made 2,000 recordings spend
        # 26 s here before the first was submitted
        by_path = {side.path.resolve(): side for side in reversed(sidecars.values())}

        def probe_of(source: Source) -> Probe | None:
            if source.cut is not None:
                side = sidecars.get(source.cut.episode_id)
            else:
                side = by_path.get(sidecar_path(source.path).resolve(),
                                   sidecars.get(recording_stem(source.path)))
            return probe(side.annotation) if side is not None else None

        return probe_of

    def _claimed(self, episode_id: str, name: str) -> str:
        return (f"{name}: episode id {episode_id!r} already comes from "
                f"{self.claims[episode_id]}")

    def check_orphans(self, sidecars: dict[str, _Sidecar], sources: list[Source]) -> None:
        """A sidecar no recording claims is a failure (unless it is beside a failed one, or
        annotates an episode whose recording failed, or a stored episode as the store holds
        it: a changed one needs its recording, which labels, checks and joins it)."""
        failed = {f.path for f in self.report.failed}
        beside_failed = {str(sidecar_path(s.path).resolve()) for s in sources
                         if str(s.path) in failed}
        stored = ({r["episode_id"]: r for r in self.old.iter_rows(named=True)}
                  if self.old is not None else {})
        for episode_id, side in sidecars.items():
            if (episode_id in self.claims or episode_id in self.failed_ids
                    or str(side.path) in beside_failed):
                continue
            row = stored.get(episode_id)
            if row is None:
                self._fail(side.path, f"{side.path}: annotation for unknown episode "
                                      f"{episode_id!r} (no recording with that id)")
            elif side.sha256 != row["annotation_sha256"]:
                self._fail(side.path, f"{side.path}: annotation differs from the store's for "
                                      f"episode {episode_id!r} and its recording is not among "
                                      "the inputs; ingest it together with its recording "
                                      f"({row['source']})")

    # -- episodes -----------------------------------------------------------------------------

    def add(self, source: Source, result: _Outcome,
            sidecars: dict[str, _Sidecar]) -> None:
        """Join, check and write one processed recording (or record its failure).

        Until the store's layout is known, recordings lacking a data-shaped column wait for
        one that has it (see :meth:`flush`), their frames on disk (:mod:`ingest.spool`).
        """
        self.done += 1
        if self.layout is None and isinstance(result, EpisodeResult):
            for c in [c for c in self.unknown if c in result.shapes]:
                self.shapes[c] = result.shapes[c]
                del self.unknown[c]
            if self.unknown:
                number, result.frames = self.spool.put(result.frames)
                self.waiting.append((source, result, number))
                return
            self.flush(sidecars)
        self._write(source, result, sidecars)

    def flush(self, sidecars: dict[str, _Sidecar]) -> None:
        """Fix the layout (a column no recording had takes its contract shape) and write the
        recordings waiting for it."""
        if self.layout is None and (self.waiting or not self.unknown):
            self.shapes |= self.unknown
            self.unknown = {}
            self.layout = Layout.build(self.cfg.entries, self.shapes)
        waiting, self.waiting = collections.deque(self.waiting), []
        while waiting:  # each result let go once written: one episode's frames in memory
            source, result, number = waiting.popleft()
            result.frames = self.spool.take(number, result.episode_id)
            self._write(source, result, sidecars)
        self.spool.close()

    def _write(self, source: Source, result: _Outcome, sidecars: dict[str, _Sidecar]) -> None:
        """Add one outcome to the version (the parent's side of the recording's boundary); an
        :class:`OSError` is the store's (it ends the run)."""
        if isinstance(result, Unexpected | DataError) and source.cut is not None:
            self.failed_ids.add(source.cut.episode_id)  # its sidecar is no orphan
        if isinstance(result, Unexpected):
            self._bug(source.name, result)
        elif isinstance(result, DataError):
            self._fail(source.name, str(result))
        else:
            try:
                self._add(source, result, sidecars)
            except DataError as exc:
                self._fail(source.name, str(exc))
                self.failed_ids.add(result.episode_id)  # its sidecar is no orphan
            except _BugError as bug:
                self._bug(source.name, bug.fault)
            except OSError:
                raise
            except Exception as exc:  # a bug, kept to this file
                self._bug(source.name, unexpected(source.name, exc))

    def _add(self, source: Source, result: EpisodeResult,
             sidecars: dict[str, _Sidecar]) -> None:
        eid = result.episode_id
        if eid in self.claims:
            raise DataError(self._claimed(eid, source.name))
        side = sidecars.get(eid)
        if side is None:
            raise DataError(f"{source.name}: no annotation for episode {eid!r} (expected a "
                            f"sidecar such as {sidecar_path(source.path).name})")
        layout = self._check_columns(source, result)
        side = self._checked(source, result, side)
        frames, unannotated = join_annotation(result, side.annotation, str(side.path),
                                              self.cfg.sync.tolerance_ns)
        row = _episode_row(result, frames, unannotated, side, layout.quality) | {
            "source": source.name, "source_sha256": self.hashes[source]}
        cut = {} if source.cut is None else {"start_ns": str(source.cut.start_ns),
                                             "end_ns": str(source.cut.end_ns)}
        builder = self._builder(layout)
        try:
            builder.add(frames, row, {
                "file": str(source.path), "sha256": self.hashes[source], "episode_id": eid,
                "annotation": str(side.path), "annotation_sha256": side.sha256, **cut})
        except DataError as exc:  # a value the store cannot hold: this file fails
            raise DataError(f"{source.name}: {exc}") from None
        self.claims[eid] = source.name
        self.report.frames_added += len(frames)
        self.report.warnings += result.warnings
        for note in result.warnings:
            log.warning("%s", note)

    def _checked(self, source: Source, result: EpisodeResult, side: _Sidecar) -> _Sidecar:
        """``side`` with its annotation checked against the recording and moved into the
        cloud's frame (:func:`ingest.annotate.check_annotation`)."""
        measured = result.measured
        if measured is None:  # the worker guessed another sidecar: measure this one here
            again = _attempt(source, self.cfg, probe(side.annotation))
            if isinstance(again, DataError):
                raise again
            if isinstance(again, Unexpected):
                raise _BugError(again)  # _write reports it as it is, with its own traceback
            measured = again.measured
            assert measured is not None
        ann = check_annotation(side.annotation, measured, str(side.path), self.cfg)
        return _Sidecar(side.path, side.sha256, ann)

    def _check_columns(self, source: Source, result: EpisodeResult) -> Layout:
        """The store's layout, after checking ``result``'s column shapes against it; a column
        the recording has no data for becomes null (zeros, not present)."""
        layout = self.layout
        assert layout is not None
        for c, shape in layout.column_shapes.items():
            if c == REFERENCE:
                continue
            if c not in result.shapes:  # no message at all: the column stays null
                result.frames.streams[c] = np.zeros((len(result.frames), *shape), np.float32)
            elif result.shapes[c] != shape:
                raise DataError(f"{source.name}: {c} samples are {_dims(result.shapes[c])}, "
                                f"the store's are {_dims(shape)}")
        return layout

    def _builder(self, layout: Layout) -> VersionBuilder:
        if self.builder is None:
            self.builder = VersionBuilder(self.root, self.previous, self.cfg.entries, layout,
                                          self.cfg.chunk_episodes)
        return self.builder

    def _fail(self, path: Path | str, message: str) -> None:
        log.error("%s", message)
        self.report.failed.append(Failure(str(path), message))

    def _bug(self, path: Path | str, fault: Unexpected) -> None:
        log.error("%s", fault.message)
        log.info("traceback of the unexpected fault in %s:\n%s", path, fault.traceback.rstrip())
        self.report.failed.append(Failure(str(path), fault.message, unexpected=True))

    def abort(self) -> None:
        """Drop the unpublished version (a run ended by an error or an interruption)."""
        self.spool.close()
        if self.builder is not None:
            self.builder.abort()

    # -- publication --------------------------------------------------------------------------

    def finish(self) -> None:
        """Publish a new version if anything was added or replaced."""
        if self.builder is None:
            self._count(self.old)
            return
        cfg = self.cfg
        published = self.builder.publish(self.seed, cfg.split.train_fraction, {
            "fps": cfg.sync.rate_hz,
            "crop": {"frame": "camera optical frame", "unit": "m", **to_dict(cfg.crop)},
            "downsampling": {"method": "farthest_point_sampling", "library": "fpsample",
                             "function": "bucket_fps_kdline_sampling",
                             **to_dict(cfg.sampling)},
            "synchronisation": {"reference": REFERENCE, "stamp": "header (log time if zero)",
                                **cfg.sync.resolved()},
            "ingest": {"config": cfg.resolved(), "content": cfg.content()},
        })
        self.report.added, self.report.replaced = published.added, published.replaced
        self.report.version, self.report.changed = published.number, True
        self._count(published.episodes)

    def _count(self, episodes: pl.DataFrame | None) -> None:
        for split in SPLITS:
            part = episodes.filter(pl.col("split") == split) if episodes is not None else None
            self.report.episodes[split] = len(part) if part is not None else 0
            self.report.frames[split] = int(part["frames"].sum()) if part is not None else 0


def _dims(shape: tuple[int, ...]) -> str:
    return "x".join(map(str, shape))
