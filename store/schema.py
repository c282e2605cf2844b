"""The data contract shared by every stage: subsets, splits, test-time conditions, metrics.

Every stage imports these names; none re-declares them. Modalities (store columns, shapes,
log roles, encoders) are the registry of :mod:`store.modalities`; shapes are not fixed here:
the store's ``dataset.json`` records each modality's shape (the marker grid of real sensors may
differ from the simulated 7 x 9), and the model builds its encoders from that shape table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from store.contract import OBJECT_SETS

__all__ = [
    "CONDITIONS",
    "FINAL_SOURCE",
    "FORMAT",
    "METRICS",
    "METRIC_NAMES",
    "NUM_POINTS",
    "OBJECT_SETS",
    "SCHEMA_VERSION",
    "SOURCES",
    "SPLITS",
    "SUBSETS",
    "SUBSET_METRICS",
    "TABLE_ONE_GROUPS",
    "VALIDATION_SOURCE",
    "Condition",
    "MetricSpec",
    "condition",
    "metric",
]

FORMAT = "unic.store/1"
SCHEMA_VERSION = 1

NUM_POINTS = 1024
"""Points per frame after crop and farthest-point sampling (the paper's M)."""

SPLITS = ("train", "val")

VALIDATION_SOURCE = "validation"
"""``metrics.parquet``'s ``source`` of a run's mean over its last K validations during
training (the paper's protocol): what the summary and the report's tables are made of."""
FINAL_SOURCE = "final"
"""``metrics.parquet``'s ``source`` of a run's final checkpoint, evaluated afresh."""
SOURCES = (VALIDATION_SOURCE, FINAL_SOURCE)

SUBSETS = ("all_contact", "single_contact", "no_contact")
"""Table I subsets: any contact; object-on-table contact only (point, line or patch); none."""

TABLE_ONE_GROUPS = ("all", "train", "valid", *SUBSETS)
"""Table I columns per object set (:data:`OBJECT_SETS`, the recording contract's), in order;
the subsets count the validation split."""


@dataclass(frozen=True)
class MetricSpec:
    """One metric: where it is computed, what it measures, how the tables show it.

    ``subsets`` are the subsets it is averaged over (the first is the one its table reports);
    ``kind`` is ``location`` (where the contact is), ``contact`` (contact versus none) or
    ``rate`` (a share of frames, not an accuracy); ``table`` the paper's table number ("II-b",
    the miss rate, is ours). Stored values are in ``unit`` and multiplied by ``scale`` for
    display (the miss rate is a fraction shown in per cent). ``needs_map``: only a head that
    predicts an affordance map has it. Lower is better for every metric. The per-frame function
    of each spec is ``unic.metrics.FUNCTIONS[name]``.
    """

    name: str
    subsets: tuple[str, ...]
    kind: Literal["location", "contact", "rate"]
    table: str
    title: str
    short: str
    unit: str
    digits: int
    scale: float = 1.0
    needs_map: bool = False

    @property
    def subset(self) -> str:
        """The subset its table reports."""
        return self.subsets[0]

    @property
    def accuracy(self) -> bool:
        """Whether it measures accuracy (plotted, compared), not a rate."""
        return self.kind != "rate"


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("chamfer_mm", ("all_contact",), "location", "II",
               "Chamfer distance (mm) of contact patch estimation on the all contact subset",
               "Chamfer (mm)", "mm", 1),
    MetricSpec("point_mm", ("single_contact",), "location", "III",
               "Distance (mm) of contact point estimation on the single contact subset",
               "Point (mm)", "mm", 1),
    MetricSpec("noncontact_mae", ("no_contact",), "contact", "IV",
               "Mean absolute error of non-contact affordance on the no contact subset",
               "No-contact MAE", "", 3, needs_map=True),
    MetricSpec("miss_rate", ("all_contact", "single_contact"), "rate", "II-b",
               "Miss rate (%): share of contact frames with an empty predicted patch, "
               "all contact subset", "Miss rate (%)", "%", 1, scale=100.0, needs_map=True),
)
"""Every metric, in the order of the results tables."""

METRIC_NAMES = tuple(m.name for m in METRICS)
"""Metric names, as they appear in every results table (``unic.metrics`` computes them)."""

SUBSET_METRICS: dict[str, tuple[str, ...]] = {
    s: tuple(m.name for m in METRICS if s in m.subsets) for s in SUBSETS}
"""Which metrics are averaged over which subset."""


def metric(name: str) -> MetricSpec:
    """The spec of metric ``name``."""
    for m in METRICS:
        if m.name == name:
            return m
    raise KeyError(f"unknown metric {name!r}; metrics are {list(METRIC_NAMES)}")


@dataclass(frozen=True)
class Condition:
    """A test-time condition: which modalities are removed (replaced by mask tokens)."""

    name: str
    removed: tuple[str, ...]
    label: str  # column heading in the paper's tables


CONDITIONS: tuple[Condition, ...] = (
    Condition("all", (), "All"),
    Condition("no_rotation", ("rotation",), "Rotation"),
    Condition("no_tactile", ("tactile",), "Tac"),
    Condition("no_wrench", ("wrench",), "FT"),
    Condition("no_wrench_tactile", ("wrench", "tactile"), "FT & Tac"),
)


def condition(name: str) -> Condition:
    """The condition called ``name``."""
    for c in CONDITIONS:
        if c.name == name:
            return c
    raise KeyError(f"unknown condition {name!r}; conditions are {[c.name for c in CONDITIONS]}")
