"""The store's data contract: modalities, columns, subsets, test-time conditions, metrics.

Every stage imports these names; none re-declares them. Shapes are not fixed here: the store's
``dataset.json`` records each modality's shape (the marker grid of real sensors may differ from
the simulated 7 x 9), and the model builds its encoders from that shape table.
"""

from __future__ import annotations

from dataclasses import dataclass

from record.contract import OBJECT_SETS

__all__ = [
    "CONDITIONS",
    "FORMAT",
    "METRIC_NAMES",
    "MODALITIES",
    "NUM_POINTS",
    "OBJECT_SETS",
    "SCHEMA_VERSION",
    "SKEW_STREAMS",
    "SPLITS",
    "SUBSETS",
    "TABLE_ONE_GROUPS",
    "Condition",
    "Modality",
    "condition",
]

FORMAT = "unic.store/1"
SCHEMA_VERSION = 1

NUM_POINTS = 1024
"""Points per frame after crop and farthest-point sampling (the paper's M)."""


@dataclass(frozen=True)
class Modality:
    """A model input: the frame columns it is read from and their physical meaning."""

    name: str
    columns: tuple[str, ...]
    unit: str
    frame: str


MODALITIES: tuple[Modality, ...] = (
    Modality("points", ("points",), "m", "camera optical frame (x right, y down, z forward)"),
    Modality("rotation", ("rotation",), "unit quaternion (x, y, z, w), w >= 0", "robot base"),
    Modality("wrench", ("wrench",), "N (force x, y, z), N*m (torque x, y, z)", "F/T sensor"),
    Modality("tactile", ("tactile_left", "tactile_right"), "mm marker displacement (dx, dy)",
             "each gel's image axes"),
)
"""In token order: point cloud, end-effector rotation, force-torque, tactile (both fingers)."""

SKEW_STREAMS = ("rotation", "wrench", "tactile_left", "tactile_right")
"""Columns synchronised to the point cloud's stamp; each has a ``skew_<name>_ns`` column."""

SPLITS = ("train", "val")

SUBSETS = ("all_contact", "single_contact", "no_contact")
"""Table I subsets: any contact; object-on-table contact only (point, line or patch); none."""

METRIC_NAMES = ("chamfer_mm", "point_mm", "noncontact_mae", "miss_rate")
"""Metric names, as they appear in every results table (``unic.metrics`` computes them)."""

TABLE_ONE_GROUPS = ("all", "train", "valid", *SUBSETS)
"""Table I columns per object set (:data:`OBJECT_SETS`, the recording contract's), in order;
the subsets count the validation split."""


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
