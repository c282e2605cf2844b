"""The Parquet episode store: schema, atomic versioned writer, reader, splits, torch dataset.

Public API (imported lazily, so ``import store`` pulls in neither polars nor torch)::

    from store import open_store
    s = open_store("stores/tiny")            # root (follows `current`) or a version folder
    s.version, s.meta, s.episodes, s.shapes, s.normalization
    f = s.frames(split="train")              # FrameArrays of numpy arrays
    f.to_torch()                             # dict of tensors (store.dataset)

``store.errors``, ``store.config``, ``store.atomic``, ``store.provenance`` and ``store.schema``
are what every stage shares. Layout and columns: docs/store.md.
"""

from __future__ import annotations

from typing import Any

__all__ = ["FrameArrays", "Store", "describe", "open_store", "table_one"]

_HOME = {"FrameArrays": "store.reader", "Store": "store.reader", "open_store": "store.reader",
         "describe": "store.info", "table_one": "store.info"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        import importlib

        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'store' has no attribute {name!r}")
