"""Read a store version: metadata, the episode index and frames as numpy arrays.

``open_store(path)`` takes the store root (it follows ``current``) or one version folder.
:meth:`Store.frames` reads the row groups of the selected episodes and returns
:class:`FrameArrays`, whose arrays are views of the Arrow buffers where the column came as one
piece without nulls (otherwise one copy, with missing values set to zero).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from store.errors import DataError
from store.schema import FORMAT, MODALITIES, SKEW_STREAMS, SUBSETS
from store.tables import frames_schema
from store.writer import CURRENT

__all__ = ["FrameArrays", "Store", "chunk_tables", "frame_arrays_from_table", "open_store"]

META_KEYS = ("format", "version", "modalities", "normalization", "sources", "ingest")
"""Top-level keys of ``dataset.json`` that readers of a version rely on."""


@dataclass
class FrameArrays:
    """F synchronised frames as numpy arrays (units: see ``Store.meta["modalities"]``).

    ``present[name]`` (F,) bool per modality of :data:`store.schema.MODALITIES`; a missing
    value is all zeros. Tactile is present only when both fingers are. Frame i's annotated
    contact points (camera frame, m) are ``contact_values[contact_offsets[i]:
    contact_offsets[i + 1]]``; none means no contact.
    """

    episode_id: np.ndarray  # (F,) str
    frame_index: np.ndarray  # (F,) int32
    time_ns: np.ndarray  # (F,) int64, cloud header stamp, ns since the Unix epoch
    points: np.ndarray  # (F, M, 3) float32, m
    rotation: np.ndarray  # (F, 4) float32, unit quaternion (x, y, z, w), w >= 0
    wrench: np.ndarray  # (F, 6) float32, N and N*m
    tactile: np.ndarray  # (F, 2, H, W, 2) float32, mm, (left, right)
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
        picked = {f.name: getattr(self, f.name)[idx] for f in fields(self)
                  if f.name not in ("present", "contact_offsets", "contact_values")}
        return FrameArrays(**picked, present={k: v[idx] for k, v in self.present.items()},
                           contact_offsets=offsets, contact_values=self.contact_values[rows])

    def to_torch(self) -> dict[str, Any]:
        """Tensors sharing memory with these arrays (see :func:`store.dataset.to_torch`)."""
        from store.dataset import to_torch

        return to_torch(self)


class Store:
    """One version of an episode store (read-only)."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.meta: dict[str, Any] = json.loads((path / "dataset.json").read_text())
            self.episodes: pl.DataFrame = pl.read_parquet(path / "episodes.parquet")
        except (OSError, ValueError, pl.exceptions.PolarsError) as exc:
            raise DataError(f"{path}: not a readable store version ({exc})") from None
        self.version: int = _check_meta(path / "dataset.json", self.meta)

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-frame shape of each modality: points (M, 3), rotation (4,), wrench (6,),
        tactile (2, H, W, 2)."""
        return _shapes(self.meta)

    @property
    def normalization(self) -> dict[str, dict[str, list[float]]]:
        """Per-channel mean and std of each modality over the train split's frames."""
        return {m.name: {k: self.meta["normalization"][m.name][k] for k in ("mean", "std")}
                for m in MODALITIES}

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
        if tables:
            table = pa.concat_tables(tables)
        else:
            grid = self.shapes["tactile"][1:3]
            table = frames_schema(self.shapes["points"][0], grid).empty_table()
        return frame_arrays_from_table(table, self.shapes)

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r}, version={self.version}, episodes={len(self.episodes)})"


def _shapes(meta: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    return {m.name: tuple(int(n) for n in meta["modalities"][m.name]["shape"])
            for m in MODALITIES}


def _check_meta(path: Path, meta: Any) -> int:
    """The version number of a ``dataset.json`` document; :class:`DataError` naming ``path``
    when it is not an object of this format with the keys and modality shapes readers use."""
    if not isinstance(meta, dict):
        raise DataError(f"{path}: not a JSON object")
    if meta.get("format") != FORMAT:
        raise DataError(f"{path}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise DataError(f"{path}: lacks the key {missing[0]!r}")
    try:
        _shapes(meta)
        return int(meta["version"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: bad 'version' or modality shapes ({type(exc).__name__}: "
                        f"{exc})") from None


def chunk_tables(folder: Path, episodes: pl.DataFrame) -> Iterator[pa.Table]:
    """The frames of ``episodes`` (rows of ``episodes.parquet``), one table per chunk file of
    the version ``folder``, in row order."""
    for (chunk,), part in episodes.group_by("chunk", maintain_order=True):
        yield _read_row_groups(folder / str(chunk), part["row_group"].to_list())


def _read_row_groups(path: Path, groups: list[int]) -> pa.Table:
    """Row groups ``groups`` of the frames file ``path``; a missing or damaged file is a
    :class:`DataError` naming it."""
    try:
        return pq.ParquetFile(path).read_row_groups(groups)
    except (OSError, pa.ArrowException) as exc:
        raise DataError(f"{path}: unreadable frames file ({type(exc).__name__}: {exc})"
                        ) from None


def open_store(path: str | Path) -> Store:
    """Open the store at ``path``: a store root (its ``current`` version) or a version folder.

    Raises :class:`DataError` naming ``path`` when it is neither.
    """
    path = Path(path)
    if (path / CURRENT).exists():
        return Store((path / CURRENT).resolve())
    if (path / "dataset.json").is_file():
        return Store(path.resolve())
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


def frame_arrays_from_table(table: pa.Table, shapes: dict[str, tuple[int, ...]]) -> FrameArrays:
    """Frames of a table of :func:`store.tables.frames_schema` as :class:`FrameArrays`."""
    col_shapes = {"rotation": shapes["rotation"], "wrench": shapes["wrench"],
                  "tactile_left": shapes["tactile"][1:], "tactile_right": shapes["tactile"][1:]}
    points, _ = _fixed(table.column("points"), shapes["points"])
    streams = {c: _fixed(table.column(c), col_shapes[c]) for c in SKEW_STREAMS}
    tactile = np.stack([streams["tactile_left"][0], streams["tactile_right"][0]], axis=1)
    contacts = table.column("contact_points").combine_chunks()  # one ListArray
    offsets = contacts.offsets.to_numpy().astype(np.int64)
    flat = contacts.flatten().flatten().to_numpy()
    present = {"points": np.ones(len(table), bool), "rotation": streams["rotation"][1],
               "wrench": streams["wrench"][1],
               "tactile": streams["tactile_left"][1] & streams["tactile_right"][1]}
    return FrameArrays(
        episode_id=table.column("episode_id").to_numpy().astype(str),
        frame_index=table.column("frame_index").to_numpy(),
        time_ns=table.column("time_ns").to_numpy(),
        points=points, rotation=streams["rotation"][0], wrench=streams["wrench"][0],
        tactile=tactile,  # (F, 2, H, W, 2)
        present=present,
        contact_offsets=offsets - offsets[0] if len(offsets) else np.zeros(1, np.int64),
        contact_values=flat.reshape(-1, 3).astype(np.float32),
    )
