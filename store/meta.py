"""``dataset.json``, both sides: what a store version says about itself, written and read here.

The store writes the keys it owns (format, version, modalities, split, counts, sources,
normalisation, provenance) and the writer of the data adds its own (ingest: fps, crop,
downsampling, synchronisation, its config). Readers rely on :data:`META_KEYS`; every other key
is information for people and tools.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from store.errors import DataError
from store.modalities import REFERENCE, Modality
from store.schema import FORMAT
from store.tables import Layout

__all__ = ["META", "META_KEYS", "describe_modalities", "json_depth", "layout", "read_meta",
           "write_meta"]

META = "dataset.json"
"""File name of a version's metadata."""

META_KEYS = ("format", "version", "modalities", "normalization", "sources")
"""Top-level keys of ``dataset.json`` that readers of a version rely on."""


def describe_modalities(entries: Sequence[Modality], lay: Layout) -> dict[str, Any]:
    """The ``modalities`` entry: per modality its columns, per-frame shape, dtype, unit, frame
    and the log roles its columns are read from."""
    shapes = lay.shapes
    return {m.name: {"columns": list(m.columns), "shape": list(shapes[m.name]),
                     "dtype": "float32", "unit": m.unit, "frame": m.frame,
                     "roles": [r.name for r in m.roles], "normalizer": m.normalizer}
            for m in entries}


def write_meta(folder: Path, meta: dict[str, Any]) -> None:
    """Write ``meta`` as ``folder/dataset.json`` (inside a version folder not yet published)."""
    (folder / META).write_text(json.dumps(meta, indent=1) + "\n")


def read_meta(folder: Path) -> tuple[dict[str, Any], int]:
    """``folder/dataset.json`` and its version number; :class:`DataError` naming the file when
    it is not an object of this format with the keys and modality shapes readers use."""
    path = folder / META
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{folder}: not a readable store version ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{path}: not a JSON object")
    if meta.get("format") != FORMAT:
        raise DataError(f"{path}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise DataError(f"{path}: lacks the key {missing[0]!r}")
    try:
        layout(meta)
        return meta, int(meta["version"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"{path}: bad 'version' or modality table ({type(exc).__name__}: "
                        f"{exc})") from None


def layout(meta: dict[str, Any]) -> Layout:
    """The frames layout a ``dataset.json`` document records (its own, not the registry's)."""
    table = meta["modalities"]
    if REFERENCE not in table:
        raise KeyError(REFERENCE)
    order = [REFERENCE, *(name for name in table if name != REFERENCE)]
    return Layout({name: (tuple(str(c) for c in table[name]["columns"]),
                          tuple(int(n) for n in table[name]["shape"])) for name in order})


_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")


def json_depth(text: str) -> int:
    """How deep JSON ``text`` nests arrays and objects (brackets inside strings not counted),
    found without parsing: ``json`` recurses once per level, so a document from outside (a
    sidecar, a checkpoint's header) is measured before it is parsed."""
    brackets = np.frombuffer(_NOT_BRACKET.sub("", _JSON_STRING.sub("", text)).encode(),
                             np.uint8)  # (B,) the structure's brackets, strings left out
    steps = np.where((brackets == ord("[")) | (brackets == ord("{")), 1, -1)
    return max(int(np.cumsum(steps).max()), 0) if brackets.size else 0
