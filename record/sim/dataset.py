"""Record a whole simulated dataset into a folder: parallel, resumable, atomic per episode.

The folder holds ``<episode>.mcap`` and ``<episode>.contacts.json`` per episode and a
``recording.json`` manifest (config, seed, provenance, status). Each file appears only when
complete (temporary name, then rename). A folder whose manifest says ``in_progress`` with the
same config and seed is resumed: complete episodes are kept, the rest recorded again (each
episode is reproducible from its own seed, so the result does not depend on where a run was
cut off or on the number of workers).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from record.annotation import sidecar_path, write_annotation
from record.sim.config import RigConfig
from record.sim.rig import GEL_IMAGE_STREAMS, EpisodeSpec, plan_episodes, simulate_episode
from record.writer import EpisodeWriter
from store.atomic import temp_final, write_json_atomic
from store.config import to_dict
from store.contract import ANNOTATION_SUFFIX
from store.errors import ConfigError
from store.provenance import provenance

__all__ = ["MANIFEST", "RecordSummary", "record_dataset", "write_episode"]

MANIFEST = "recording.json"
MANIFEST_FORMAT = "unic.recording/1"


@dataclass(frozen=True)
class RecordSummary:
    """What a recording run did."""

    out: Path
    episodes: int
    recorded: int
    frames: int
    bytes: int
    seconds: float


def write_episode(spec: EpisodeSpec, cfg: RigConfig, out: Path) -> tuple[int, int]:
    """Simulate and write one episode (MCAP, then its sidecar); returns (frames, bytes)."""
    episode = simulate_episode(spec, cfg)
    path = out / f"{spec.episode_id}.mcap"
    with EpisodeWriter(path, episode.info,
                       topics={k: topic for k, (topic, _) in GEL_IMAGE_STREAMS.items()},
                       msgtypes={k: msgtype for k, (_, msgtype) in GEL_IMAGE_STREAMS.items()}
                       ) as writer:
        for m in episode.messages:
            writer.write(m.role, m.content, m.log_ns)
    write_annotation(sidecar_path(path), episode.annotation)
    frames = sum(m.role == "points" for m in episode.messages)
    return frames, path.stat().st_size


def _complete(spec: EpisodeSpec, out: Path) -> bool:
    path = out / f"{spec.episode_id}.mcap"
    return path.is_file() and sidecar_path(path).is_file()


def _bytes(out: Path, specs: list[EpisodeSpec]) -> int:
    """Size of the recording's MCAP files."""
    return sum((out / f"{s.episode_id}.mcap").stat().st_size for s in specs)


def _prepare(out: Path, manifest: dict, overwrite: bool, reuse: bool) -> bool:
    """Refuse a folder we would clobber; clean our own leftovers; resume a matching run.

    Returns True when ``out`` already holds this very recording, complete, and ``reuse``."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    if not out.is_dir():
        return False
    entries = list(out.iterdir())
    leftovers = [p for p in entries if p.is_file() and _ours(temp_final(p) or "")]
    if overwrite:
        for p in leftovers + [p for p in entries if p.is_file() and _ours(p.name)]:
            p.unlink()
        return False
    if len(leftovers) < len(entries):
        old = _old_manifest(out)  # before anything is removed: a stranger's folder is kept
        same = old.get("config") == manifest["config"] and old.get("seed") == manifest["seed"]
        if same and old.get("status") == "complete" and reuse:
            return True
        if old.get("status") == "complete" or not same:
            why = ("holds a complete recording" if same else
                   "holds a recording of another config/seed")
            raise ConfigError(f"{out}: {why}; pass --overwrite to record again")
    for p in leftovers:
        p.unlink()  # a partial file of an interrupted run
    return False


def _ours(name: str) -> bool:
    """Whether ``name`` is one of the recorder's own files (an episode, a sidecar, the
    manifest)."""
    return name.endswith(".mcap") or name.endswith(ANNOTATION_SUFFIX) or name == MANIFEST


def _old_manifest(out: Path) -> dict:
    """The manifest of the recording in ``out``; a folder without a readable one is refused."""
    existing = out / MANIFEST
    if not existing.is_file():
        raise ConfigError(f"{out}: folder exists and is not a recording; pass --overwrite to "
                          "record into it")
    try:
        old = json.loads(existing.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        raise ConfigError(f"{existing}: unreadable manifest; pass --overwrite") from None
    if not isinstance(old, dict):
        raise ConfigError(f"{existing}: manifest is not a JSON object; pass --overwrite")
    return old


def _run(todo: list[EpisodeSpec], cfg: RigConfig, out: Path, workers: int) -> Iterator[int]:
    """Write the episodes of ``todo``, in this process or a pool; yields frames per episode."""
    if workers == 1 or len(todo) <= 1:
        for spec in todo:
            yield write_episode(spec, cfg, out)[0]
        return
    # spawn, not fork: open3d's ray caster keeps threads that a forked child must not inherit.
    with cf.ProcessPoolExecutor(min(workers, len(todo)),
                                mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(write_episode, s, cfg, out) for s in todo]
        try:
            for fut in cf.as_completed(futures):
                yield fut.result()[0]
        finally:
            for f in futures:
                f.cancel()


def record_dataset(cfg: RigConfig, out: str | Path, seed: int, preset: str | None = None,
                   overwrite: bool = False, workers: int = 0, reuse: bool = False,
                   progress: Callable[[int, int, int], None] | None = None) -> RecordSummary:
    """Record the dataset of ``cfg`` with ``seed`` into ``out`` with ``workers`` processes
    (0 = one per core).

    ``progress(done, total, frames)`` is called after each episode. Raises
    :class:`ConfigError` for a negative ``seed`` or when ``out`` holds something this run must
    not overwrite (with ``reuse``, a complete recording of the same config and seed is kept as
    it is), and :class:`DataError` for an episode whose world cannot be built.
    """
    if seed < 0:
        raise ConfigError(f"rig seed must be >= 0, got {seed}")
    out = Path(out)
    manifest = {"format": MANIFEST_FORMAT, "status": "in_progress", "preset": preset,
                "seed": seed, "config": to_dict(cfg), "provenance": provenance()}
    specs = plan_episodes(cfg, seed)
    if _prepare(out, manifest, overwrite, reuse):
        return RecordSummary(out, len(specs), 0, 0, _bytes(out, specs), 0.0)
    out.mkdir(parents=True, exist_ok=True)
    manifest["episodes"] = len(specs)
    write_json_atomic(out / MANIFEST, manifest)
    todo = [s for s in specs if not _complete(s, out)]
    start = time.perf_counter()
    frames = 0
    workers = workers or os.cpu_count() or 1
    if progress:
        progress(len(specs) - len(todo), len(specs), 0)
    for done, episode_frames in enumerate(_run(todo, cfg, out, workers), start=1):
        frames += episode_frames
        if progress:
            progress(len(specs) - len(todo) + done, len(specs), frames)
    total_bytes = _bytes(out, specs)
    manifest.update(status="complete", bytes=total_bytes)
    write_json_atomic(out / MANIFEST, manifest)
    return RecordSummary(out, len(specs), len(todo), frames, total_bytes,
                         time.perf_counter() - start)
