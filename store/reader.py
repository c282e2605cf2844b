"""Read a store version: metadata, the episode index and frames as numpy arrays.

``open_store(path)`` takes the store root (it follows ``current``) or one version folder.
:meth:`Store.frames` reads the row groups of the selected episodes and returns
:class:`FrameArrays`, whose arrays are views of the Arrow buffers where the column came as one
piece without nulls (otherwise one copy, with missing values set to zero).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from store.config import from_mapping
from store.contract import FT_MOUNT, Mount
from store.digests import FILES_KEY, Damage, check_version
from store.errors import ConfigError, DataError
from store.meta import META, layout, read_meta
from store.schema import SUBSETS
from store.tables import Layout
from store.writer import CURRENT, version_dirs

__all__ = ["FrameArrays", "Store", "check_intact", "chunk_tables", "frame_arrays_from_table",
           "open_store", "same_version", "verify_store", "version_entry"]


@dataclass
class FrameArrays:
    """F synchronised frames as numpy arrays (units: see ``Store.meta["modalities"]``).

    ``values[name]`` (F, *shape) float32 and ``present[name]`` (F,) bool per modality of the
    store (the point cloud ``values["points"]`` (F, M, 3) in metres, camera frame, always
    present); a missing value is all zeros. A modality of several columns (tactile: left and
    right) is present only when every column is. Frame i's annotated contact points (camera
    frame, m) are ``contact_values[contact_offsets[i]:contact_offsets[i + 1]]``; none means no
    contact.
    """

    episode_id: np.ndarray  # (F,) str
    frame_index: np.ndarray  # (F,) int32
    time_ns: np.ndarray  # (F,) int64, cloud header stamp, ns since the Unix epoch
    values: dict[str, np.ndarray]  # modality -> (F, *shape) float32
    present: dict[str, np.ndarray]  # modality -> (F,) bool
    contact_offsets: np.ndarray  # (F + 1,) int64
    contact_values: np.ndarray  # (C, 3) float32, m

    def __len__(self) -> int:
        return len(self.frame_index)

    def select(self, mask_or_indices: np.ndarray | Sequence[int]) -> FrameArrays:
        """The frames picked by a boolean mask (F,) or an index array (copies)."""
        idx = np.asarray(mask_or_indices)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"mask has shape {idx.shape}, expected ({len(self)},)")
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64)
        counts = np.diff(self.contact_offsets)[idx]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        starts = self.contact_offsets[idx]
        rows = (np.repeat(starts - offsets[:-1], counts) + np.arange(offsets[-1])).astype(
            np.int64)
        return FrameArrays(self.episode_id[idx], self.frame_index[idx], self.time_ns[idx],
                           {k: v[idx] for k, v in self.values.items()},
                           {k: v[idx] for k, v in self.present.items()},
                           offsets, self.contact_values[rows])


class Store:
    """One version of an episode store (read-only). Its files are checked against the
    digests of its ``dataset.json`` first (``verify``; :mod:`store.digests`)."""

    def __init__(self, path: Path, verify: bool = True):
        self.path = path
        self.meta, self.version = read_meta(path)
        if verify:
            check_intact(path, self.meta)
        try:
            self.episodes: pl.DataFrame = pl.read_parquet(path / "episodes.parquet")
        except (OSError, ValueError, pl.exceptions.PolarsError) as exc:
            raise DataError(f"{path}: not a readable store version ({exc})") from None
        self.layout: Layout = layout(self.meta)

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-frame shape of each modality of the store, e.g. points (M, 3), rotation (4,),
        wrench (6,), tactile (2, H, W, 2)."""
        return self.layout.shapes

    @property
    def normalization(self) -> dict[str, dict[str, list[float]]]:
        """Per-channel mean and std of each modality over the train split's frames."""
        return {name: {k: self.meta["normalization"][name][k] for k in ("mean", "std")}
                for name in self.shapes}

    @property
    def ft_mount(self) -> Mount:
        """Where the rig's F/T sensor sits in the TCP frame: its ingest config's ``ft_mount``
        (a store ingested before that key existed has the recording contract's)."""
        found = self.meta.get("ingest", {}).get("config", {}).get("ft_mount")
        if found is None:
            return FT_MOUNT
        try:
            return from_mapping(Mount, found, str(self.path / META))
        except ConfigError as exc:
            raise DataError(str(exc)) from None

    def select_episodes(self, split: str | None = None, object_set: str | None = None,
                        subset: str | None = None,
                        episodes: Sequence[str] | None = None) -> pl.DataFrame:
        """Rows of ``episodes`` matching every given filter (in store order)."""
        df = self.episodes
        if split is not None:
            df = df.filter(pl.col("split") == split)
        if object_set is not None:
            df = df.filter(pl.col("object_set") == object_set)
        if subset is not None:
            if subset not in SUBSETS:
                raise ValueError(f"unknown subset {subset!r}; subsets are {SUBSETS}")
            df = df.filter(pl.col(subset))
        if episodes is not None:
            unknown = sorted(set(episodes) - set(self.episodes["episode_id"]))
            if unknown:
                raise DataError(f"{self.path}: no episode {unknown[0]!r} in this store")
            df = df.filter(pl.col("episode_id").is_in(list(episodes)))
        return df

    def frames(self, split: str | None = None, object_set: str | None = None,
               subset: str | None = None,
               episodes: Sequence[str] | None = None) -> FrameArrays:
        """Frames of the episodes matching every given filter, in store order."""
        rows = self.select_episodes(split, object_set, subset, episodes)
        tables = list(chunk_tables(self.path, rows))
        table = pa.concat_tables(tables) if tables else self.layout.frames_schema().empty_table()
        return frame_arrays_from_table(table, self.layout)

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r}, version={self.version}, episodes={len(self.episodes)})"


def version_entry(store: Store) -> dict[str, Any]:
    """What a run records of the store version it used: its path, number and creation time
    (the number alone does not tell two stores apart)."""
    return {"path": str(store.path), "version": store.version,
            "created": store.meta.get("created")}


def same_version(recorded: Mapping[str, Any], entry: Mapping[str, Any]) -> bool:
    """Whether a run's ``recorded`` store entry names the version of ``entry``
    (:func:`version_entry`): the same number and creation time; the number alone for a run
    recorded before the time was kept."""
    if "created" not in recorded:
        return recorded.get("version") == entry["version"]
    return (recorded.get("version"), recorded["created"]) == (entry["version"], entry["created"])


def chunk_tables(folder: Path, episodes: pl.DataFrame,
                 columns: Sequence[str] | None = None) -> Iterator[pa.Table]:
    """The frames of ``episodes`` (rows of ``episodes.parquet``), one table per chunk file of
    the version ``folder``, in row order; ``columns`` (default: all) are read."""
    for (chunk,), part in episodes.group_by("chunk", maintain_order=True):
        yield _read_row_groups(folder / str(chunk), part["row_group"].to_list(), columns)


def _read_row_groups(path: Path, groups: list[int],
                     columns: Sequence[str] | None = None) -> pa.Table:
    """Row groups ``groups`` of the frames file ``path``; a missing or damaged file is a
    :class:`DataError` naming it."""
    try:
        return pq.ParquetFile(path).read_row_groups(groups, columns=columns)
    except (OSError, pa.ArrowException) as exc:
        raise DataError(f"{path}: unreadable frames file ({type(exc).__name__}: {exc})"
                        ) from None


def check_intact(folder: Path, meta: dict) -> None:
    """Raise a :class:`DataError` naming the first damaged file of version ``folder`` (and
    its episodes) when a file is not as ``meta``'s digests say."""
    damage = check_version(folder, meta)
    if damage:
        more = f" and {len(damage) - 1} more files" if len(damage) > 1 else ""
        raise DataError(f"{damage[0].message}{more}: the store version is damaged (unic "
                        "verify STORE lists every damaged file)")


def open_store(path: str | Path, verify: bool = True) -> Store:
    """Open the store at ``path``: a store root (its ``current`` version) or a version folder,
    its files checked against their digests unless ``verify`` is False.

    Raises :class:`DataError` naming ``path`` when it is neither, or naming the damaged file.
    """
    path = Path(path)
    if (path / CURRENT).exists():
        return Store((path / CURRENT).resolve(), verify)
    if (path / META).is_file():
        return Store(path.resolve(), verify)
    raise DataError(f"{path}: not a store (no '{CURRENT}' version and no dataset.json)")


def _fixed(column: pa.ChunkedArray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """A nested fixed-size float32 list column as (F, *shape) array and its (F,) validity."""
    parts, valid = [], []
    for chunk in column.chunks:
        # .values, not .flatten(): flatten skips null slots, which would shift every row after.
        leaf, start = chunk, 0
        for n in shape:
            leaf, start = leaf.values, (leaf.offset + start) * n
        count = len(chunk) * int(np.prod(shape))
        values = np.frombuffer(leaf.buffers()[1], np.float32, count=count,
                               offset=(leaf.offset + start) * 4)
        ok = np.ones(len(chunk), bool) if chunk.null_count == 0 else ~chunk.is_null().to_numpy(
            zero_copy_only=False)
        parts.append(values.reshape(len(chunk), *shape))  # (F_chunk, *shape)
        valid.append(ok)
    if not parts:
        return np.zeros((0, *shape), np.float32), np.zeros(0, bool)
    values = parts[0] if len(parts) == 1 else np.concatenate(parts)
    present = np.concatenate(valid)
    if not present.all():
        values = values.copy()
        values[~present] = 0.0
    return values, present


def frame_arrays_from_table(table: pa.Table, lay: Layout) -> FrameArrays:
    """Frames of a table of ``lay.frames_schema()`` as :class:`FrameArrays`."""
    shapes = lay.column_shapes
    columns = {c: _fixed(table.column(c), shapes[c]) for c in shapes}
    values, present = {}, {}
    for name, (cols, _) in lay.modalities.items():
        parts = [columns[c] for c in cols]
        values[name] = parts[0][0] if len(parts) == 1 else np.stack([v for v, _ in parts],
                                                                    axis=1)  # (F, K, ...)
        present[name] = np.logical_and.reduce([ok for _, ok in parts])
    contacts = table.column("contact_points").combine_chunks()  # one ListArray
    offsets = contacts.offsets.to_numpy().astype(np.int64)
    flat = contacts.flatten().flatten().to_numpy()
    return FrameArrays(
        episode_id=table.column("episode_id").to_numpy().astype(str),
        frame_index=table.column("frame_index").to_numpy(),
        time_ns=table.column("time_ns").to_numpy(),
        values=values, present=present,
        contact_offsets=offsets - offsets[0] if len(offsets) else np.zeros(1, np.int64),
        contact_values=flat.reshape(-1, 3).astype(np.float32),
    )


def verify_store(root: Path) -> tuple[list[Path], list[Path], list[Damage]]:
    """Check every published version of the store at ``root``: the versions checked, those
    without digests (written before them), and every damage found (a chunk shared by hard
    link is named once per version holding it); a version whose ``dataset.json`` cannot be
    read is one damage."""
    checked: list[Path] = []
    undigested: list[Path] = []
    damage: list[Damage] = []
    for _, folder in sorted(version_dirs(root).items()):
        checked.append(folder)
        try:
            meta, _ = read_meta(folder)
        except DataError as exc:
            damage.append(Damage(folder, "dataset.json", str(exc).removeprefix(f"{folder}: ")))
            continue
        if FILES_KEY not in meta:
            undigested.append(folder)
        damage += check_version(folder, meta)
    return checked, undigested, damage
