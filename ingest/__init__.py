"""Ingest: MCAP / rosbag2 recordings + annotation sidecars -> a version of the episode store.

Public API (imported lazily, so ``import ingest`` is cheap)::

    from ingest import ingest, load_ingest_config
    cfg = load_ingest_config(path_or_None, overrides)   # IngestConfig
    report = ingest([Path("data/tiny")], Path("stores/tiny"), cfg, seed=0, workers=0)
    report.ok, report.failed, report.summary_table()

See docs/ingest.md for inputs, the topic mapping, decoding, synchronisation, crop and sampling,
and the fault table.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Failure", "IngestConfig", "IngestReport", "ingest", "load_ingest_config"]

_HOME = {"Failure": "ingest.report", "IngestReport": "ingest.report",
         "IngestConfig": "ingest.config", "load_ingest_config": "ingest.config",
         "ingest": "ingest.pipeline"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        import importlib

        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'ingest' has no attribute {name!r}")
