"""``ingest``: recordings + sidecars -> a new version of the episode store.

1. Find recordings and sidecars, hash them (threads), read every sidecar.
2. Skip what the store already holds with the same content (recording and sidecar hashes);
   the ingest config's content part must equal the store's.
3. Process the rest in a process pool (:func:`ingest.episode.process_recording`), consume the
   results in path order (so the output does not depend on the number of workers), join the
   annotations and write each episode as one row group of a new chunk.
4. Keep the previous version's unchanged chunks by hard link, rewrite a chunk only when one
   of its episodes is replaced, split the new episodes, compute the train-split statistics,
   and publish the version (one rename) and ``current`` (one symlink replace).

File-level faults are collected in the report; the other recordings are still ingested.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as dt
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from ingest.annotate import join_annotation, labels
from ingest.config import IngestConfig
from ingest.episode import EpisodeResult, process_recording
from ingest.report import Failure, IngestReport
from ingest.sources import Source, discover, hash_files, unreadable
from record.annotation import ContactAnnotation, read_annotation, sidecar_path
from record.contract import TACTILE_GRID
from store.config import to_dict
from store.errors import ConfigError, DataError
from store.provenance import provenance, tool_version
from store.reader import Store, open_store
from store.schema import FORMAT, MODALITIES, SCHEMA_VERSION, SPLITS
from store.splits import assign_splits, subset_flags
from store.stats import train_normalization
from store.tables import (
    EPISODE_QUALITY,
    EpisodeFrames,
    episodes_schema,
    frames_schema,
    modality_shapes,
)
from store.writer import CURRENT, VERSIONS, VersionWriter, version_dirs, write_lock

__all__ = ["Progress", "ingest"]

Progress = Callable[[int, int, int], None]
"""``progress(recordings done, recordings to process, frames so far)``."""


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
    :class:`ConfigError` for unusable arguments (a missing input, a folder that is not a
    store, a config whose content part differs from the store's, a negative seed).
    """
    start = time.perf_counter()
    if seed < 0:
        raise ConfigError(f"split seed must be >= 0, got {seed}")
    store = Path(store)
    _check_store_folder(store)
    found = discover([Path(p) for p in inputs])
    with write_lock(store):
        previous = open_store(store) if (store / CURRENT).exists() else None
        if previous is not None:
            _check_config(previous, config)
        run = _Run(store, config, seed, previous, len(found.sources))
        sidecars = run.read_sidecars(found.sidecars)
        todo = run.plan(found.sources, sidecars)
        if progress:
            progress(0, len(todo), 0)
        for source, result in _process(todo, config, workers):
            run.add(source, result, sidecars)
            if progress:
                progress(run.done, len(todo), run.report.frames_added)
        run.flush(sidecars)
        run.check_orphans(sidecars, found.sources)
        run.finish()
    run.report.seconds = time.perf_counter() - start
    return run.report


def _check_store_folder(store: Path) -> None:
    if store.exists() and not store.is_dir():
        raise ConfigError(f"{store}: exists and is not a store folder")
    entries = {p.name for p in store.iterdir()} - {".lock"} if store.is_dir() else set()
    if entries and VERSIONS not in entries:
        raise ConfigError(f"{store}: folder exists and is not a store (no {VERSIONS}/); "
                          "choose another store path")


def _check_config(previous: Store, config: IngestConfig) -> None:
    stored = previous.meta["ingest"]["content"]
    wanted = config.content()
    for key in wanted:
        if stored.get(key) != wanted[key]:
            raise ConfigError(f"{previous.path}: store was ingested with another '{key}' "
                              f"config ({stored.get(key)} != {wanted[key]}); ingest into a "
                              "new store")


def _process(todo: list[Source], cfg: IngestConfig,
             workers: int) -> Iterator[tuple[Source, EpisodeResult | DataError]]:
    """Process ``todo`` in a pool; yields (source, result or file fault) in ``todo`` order."""
    workers = min(workers or os.cpu_count() or 1, len(todo))
    if workers <= 1:
        for s in todo:
            yield s, _attempt(str(s.path), s.kind, cfg)
        return
    # spawn, not fork: the parent may hold polars/arrow thread pools a forked child must not.
    with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_attempt, str(s.path), s.kind, cfg) for s in todo]
        try:
            for s, fut in zip(todo, futures, strict=True):
                yield s, fut.result()
        finally:
            for f in futures:
                f.cancel()


def _attempt(path: str, kind: str, cfg: IngestConfig) -> EpisodeResult | DataError:
    """The processed recording, or its file-level fault (an unreadable file included)."""
    try:
        return process_recording(path, kind, cfg)
    except DataError as exc:
        return exc
    except OSError as exc:
        return unreadable(path, exc)


def _episode_row(result: EpisodeResult, frames: EpisodeFrames, unannotated: int,
                 side: _Sidecar) -> dict[str, Any]:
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
            "split": None, "added_version": None,
            **subset_flags(lab.contact_kind, lab.contact_surface),
            **{q: int(quality[q]) for q in EPISODE_QUALITY},
            "max_skew_ms": float(max(skews)) / 1e6 if skews else None}


class _Run:
    """State of one ingest run: the previous version, what is kept, added and failed."""

    def __init__(self, root: Path, cfg: IngestConfig, seed: int, previous: Store | None,
                 recordings: int):
        self.root, self.cfg, self.seed, self.previous = root, cfg, seed, previous
        self.report = IngestReport(root, previous.version if previous else None, False,
                                   recordings)
        self.old = previous.episodes if previous is not None else None
        self.grid: tuple[int, int] | None = None  # the store's tactile (H, W), once known
        self.waiting: list[tuple[Source, EpisodeResult]] = []  # no tactile data, no grid yet
        if previous is not None:
            _, h, w, _ = previous.shapes["tactile"]
            self.grid = (h, w)
        self.rows: list[dict[str, Any]] = []
        self.sources: dict[str, dict[str, str]] = {}  # episode id -> dataset.json sources entry
        self.claims: dict[str, Path] = {}  # episode id -> the input that gives it in this run
        self.hashes: dict[Path, str] = {}
        self.writer: VersionWriter | None = None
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
            row = by_hash.get(self.hashes[s.path])
            side = sidecars.get(row["episode_id"]) if row else None
            if not row or (side is not None and side.sha256 != row["annotation_sha256"]):
                todo.append(s)
            elif row["episode_id"] in self.claims:  # a second copy of a stored recording
                self._fail(s.path, self._claimed(row["episode_id"], s.path))
            else:
                self.claims[row["episode_id"]] = s.path
                self.report.unchanged.append(row["episode_id"])
        return todo

    def _hash(self, sources: list[Source]) -> list[Source]:
        """Hash every recording into ``hashes``; the unreadable ones fail."""
        readable = []
        for s, sha in zip(sources, hash_files([s.files() for s in sources], 4), strict=True):
            if isinstance(sha, DataError):
                self._fail(s.path, str(sha))
            else:
                self.hashes[s.path] = sha
                readable.append(s)
        return readable

    def _claimed(self, episode_id: str, path: Path) -> str:
        return (f"{path}: episode id {episode_id!r} already comes from "
                f"{self.claims[episode_id]}")

    def check_orphans(self, sidecars: dict[str, _Sidecar], sources: list[Source]) -> None:
        """A sidecar no recording claims is a failure (unless it is beside a failed one)."""
        claimed = set(self.claims)
        failed = {f.path for f in self.report.failed}
        beside_failed = {str(sidecar_path(s.path).resolve()) for s in sources
                         if str(s.path) in failed}
        stored = set(self.old["episode_id"]) if self.old is not None else set()
        for episode_id, side in sidecars.items():
            # a sidecar of a stored episode whose recording was not given is not an orphan
            if episode_id in claimed | stored or str(side.path) in beside_failed:
                continue
            self._fail(side.path, f"{side.path}: annotation for unknown episode "
                                  f"{episode_id!r} (no recording with that id)")

    # -- episodes -----------------------------------------------------------------------------

    def add(self, source: Source, result: EpisodeResult | DataError,
            sidecars: dict[str, _Sidecar]) -> None:
        """Join, check and write one processed recording (or record its failure).

        A new store's tactile grid is that of the first recording with tactile data; those
        without any wait for it (see :meth:`flush`).
        """
        self.done += 1
        if self.grid is None and isinstance(result, EpisodeResult):
            if result.tactile_grid is None:
                self.waiting.append((source, result))
                return
            self.grid = result.tactile_grid
            self.flush(sidecars)
        self._write(source, result, sidecars)

    def flush(self, sidecars: dict[str, _Sidecar]) -> None:
        """Write the recordings waiting for the tactile grid (the contract's grid when no
        recording had tactile data)."""
        if self.waiting and self.grid is None:
            self.grid = TACTILE_GRID
        waiting, self.waiting = self.waiting, []
        for source, result in waiting:
            self._write(source, result, sidecars)

    def _write(self, source: Source, result: EpisodeResult | DataError,
               sidecars: dict[str, _Sidecar]) -> None:
        try:
            if isinstance(result, DataError):
                raise result
            self._add(source, result, sidecars)
        except DataError as exc:
            self._fail(source.path, str(exc))

    def _add(self, source: Source, result: EpisodeResult,
             sidecars: dict[str, _Sidecar]) -> None:
        eid = result.episode_id
        if eid in self.claims:
            raise DataError(self._claimed(eid, source.path))
        side = sidecars.get(eid)
        if side is None:
            raise DataError(f"{source.path}: no annotation for episode {eid!r} (expected a "
                            f"sidecar such as {sidecar_path(source.path).name})")
        self._check_grid(source, result)
        frames, unannotated = join_annotation(result, side.annotation, str(side.path),
                                              self.cfg.sync.tolerance_ns)
        writer = self._writer()
        chunk, row_group = writer.add_episode(frames.to_arrow(writer.schema))
        self.rows.append(_episode_row(result, frames, unannotated, side) | {
            "source": str(source.path), "source_sha256": self.hashes[source.path],
            "split_seed": self.seed, "chunk": chunk, "row_group": row_group})
        self.sources[eid] = {"file": str(source.path), "sha256": self.hashes[source.path],
                             "episode_id": eid, "annotation": str(side.path),
                             "annotation_sha256": side.sha256}
        self.claims[eid] = source.path
        self.report.frames_added += len(frames)

    def _check_grid(self, source: Source, result: EpisodeResult) -> None:
        assert self.grid is not None
        if result.tactile_grid is None:  # no tactile message at all: columns stay null
            for c in ("tactile_left", "tactile_right"):
                result.frames.streams[c] = np.zeros((len(result.frames), *self.grid, 2),
                                                    np.float32)
        elif result.tactile_grid != self.grid:
            h, w = result.tactile_grid
            raise DataError(f"{source.path}: tactile grid {h}x{w} differs from the store's "
                            f"{self.grid[0]}x{self.grid[1]}")

    def _writer(self) -> VersionWriter:
        if self.writer is None:
            assert self.grid is not None
            versions = version_dirs(self.root)
            chunks = [int(r.removeprefix("frames/chunk-").removesuffix(".parquet"))
                      for r in (self.old["chunk"].unique() if self.old is not None else [])]
            self.writer = VersionWriter(
                self.root, max(versions, default=0) + 1,
                frames_schema(self.cfg.sampling.points, self.grid), self.cfg.chunk_episodes,
                first_chunk=max(chunks, default=-1) + 1)
        return self.writer

    def _fail(self, path: Path | str, message: str) -> None:
        self.report.failed.append(Failure(str(path), message))

    # -- publication --------------------------------------------------------------------------

    def finish(self) -> None:
        """Publish a new version if anything was added or replaced."""
        if self.writer is None:
            self._count(self.old)
            return
        try:
            self.writer.close_chunk()
            episodes = self._episodes_table(self.writer)
            self.writer.close_chunk()  # rewritten row groups of partly replaced chunks
            meta = self._meta(episodes, self.writer)
            schema = episodes_schema()
            self.writer.publish(meta, episodes.to_arrow().select(schema.names).cast(schema))
        finally:
            if not self.writer.final.exists():
                self.writer.abort()
        new_ids = {r["episode_id"] for r in self.rows}
        old_ids = set(self.old["episode_id"]) if self.old is not None else set()
        self.report.added = sorted(new_ids - old_ids)
        self.report.replaced = sorted(new_ids & old_ids)
        self.report.version, self.report.changed = self.writer.number, True
        self._count(episodes)

    def _count(self, episodes: pl.DataFrame | None) -> None:
        for split in SPLITS:
            part = episodes.filter(pl.col("split") == split) if episodes is not None else None
            self.report.episodes[split] = len(part) if part is not None else 0
            self.report.frames[split] = int(part["frames"].sum()) if part is not None else 0

    def _episodes_table(self, writer: VersionWriter) -> pl.DataFrame:
        """Kept rows of the previous version (chunks linked or rewritten) + the new rows,
        with splits, in store order."""
        new = pl.from_arrow(pa.Table.from_pylist(self.rows, schema=episodes_schema()))
        assert isinstance(new, pl.DataFrame)
        kept = self._keep_previous(writer, set(new["episode_id"]))
        old = {r["episode_id"]: r for r in (self.old.iter_rows(named=True)
                                            if self.old is not None else [])}
        added = dict(zip(new["episode_id"], new["object_set"], strict=True))
        # A replaced episode keeps its split (and split seed) unless its object set changed.
        carried = {e for e, o in added.items() if e in old and old[e]["object_set"] == o}
        fresh = {e: o for e, o in added.items() if e not in carried}
        others = {e: (old[e]["object_set"], old[e]["split"])
                  for e in [*kept["episode_id"], *carried]}
        splits = {e: old[e]["split"] for e in carried} | assign_splits(
            fresh, others, self.seed, self.cfg.split.train_fraction)
        seeds = {e: old[e]["split_seed"] if e in carried else self.seed for e in added}
        new = new.with_columns(pl.col("episode_id").replace_strict(splits).alias("split"),
                               pl.col("episode_id").replace_strict(seeds, return_dtype=pl.Int64)
                               .alias("split_seed"),
                               pl.lit(writer.number, pl.Int32).alias("added_version"))
        return pl.concat([kept, new]).sort("chunk", "row_group")

    def _keep_previous(self, writer: VersionWriter, replaced: set[str]) -> pl.DataFrame:
        """Rows of the previous version not replaced; their chunks linked, or rewritten
        without the replaced episodes."""
        if self.old is None or self.previous is None:
            empty = pl.from_arrow(episodes_schema().empty_table())
            assert isinstance(empty, pl.DataFrame)
            return empty
        parts = []
        for (chunk,), rows in self.old.group_by("chunk", maintain_order=True):
            keep = rows.filter(~pl.col("episode_id").is_in(list(replaced))).sort("row_group")
            if len(keep) == len(rows):
                writer.link_chunk(self.previous.path, str(chunk))
            elif len(keep):
                placed = writer.copy_row_groups(self.previous.path, str(chunk),
                                                keep["row_group"].to_list())
                keep = keep.with_columns(pl.Series("chunk", [c for c, _ in placed]),
                                         pl.Series("row_group", [g for _, g in placed],
                                                   pl.Int32))
            parts.append(keep)
        return pl.concat(parts)

    def _meta(self, episodes: pl.DataFrame, writer: VersionWriter) -> dict[str, Any]:
        cfg = self.cfg
        assert self.grid is not None
        shapes = modality_shapes(cfg.sampling.points, self.grid)
        kept = set(episodes["episode_id"])
        sources = {s["episode_id"]: s for s in (self.previous.meta["sources"] if self.previous
                                                else []) if s["episode_id"] in kept}
        sources.update(self.sources)
        return {
            "format": FORMAT, "schema_version": SCHEMA_VERSION, "version": writer.number,
            "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "fps": cfg.sync.rate_hz,
            "modalities": {m.name: {"columns": list(m.columns), "shape": list(shapes[m.name]),
                                    "dtype": "float32", "unit": m.unit, "frame": m.frame}
                           for m in MODALITIES},
            "crop": {"frame": "camera optical frame", "unit": "m", **to_dict(cfg.crop)},
            "downsampling": {"method": "farthest_point_sampling", "library": "fpsample",
                             "function": "bucket_fps_kdline_sampling",
                             **to_dict(cfg.sampling)},
            "synchronisation": {"reference": "points", "stamp": "header (log time if zero)",
                                **cfg.sync.resolved()},
            "split": {"seed": self.seed, "train_fraction": cfg.split.train_fraction,
                      "seeds": sorted(set(episodes["split_seed"].to_list()))},
            "counts": {"episodes": len(episodes), "frames": int(episodes["frames"].sum())},
            "sources": [sources[e] for e in sorted(sources)],
            "tool_version": tool_version(), "provenance": provenance(),
            "normalization": train_normalization(writer.tmp, episodes, shapes),
            "ingest": {"config": cfg.resolved(), "content": cfg.content()},
        }
