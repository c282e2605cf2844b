"""What the report shows and how it names it: methods, metrics, object sets, conditions.

The names in the results files are the contract's (``docs/architecture.md``); the labels are
the paper's. Conditions and subsets come from :mod:`store.schema` and are never re-declared.
"""

from __future__ import annotations

from dataclasses import dataclass

from store.schema import CONDITIONS, METRIC_NAMES, OBJECT_SETS, SUBSETS, Condition

__all__ = [
    "CONDITION_NAMES",
    "METHODS",
    "METHOD_LABELS",
    "METRICS",
    "METRIC_NAMES",
    "OBJECTS",
    "OBJECT_LABELS",
    "REMOVALS",
    "MetricSpec",
    "condition_heading",
    "condition_label",
    "method_label",
    "method_order",
    "metric_spec",
    "not_applicable",
]

METHODS: tuple[str, ...] = ("unic", "unic_nomask", "e2e", "visual")
"""Known methods in the paper's row order."""

METHOD_LABELS: dict[str, str] = {
    "unic": "UNIC",
    "unic_nomask": "UNIC w/o Masked Fusion",
    "e2e": "E2E Regression",
    "visual": "Visual Estimation",
}

OBJECTS: tuple[str, ...] = OBJECT_SETS
OBJECT_LABELS: dict[str, str] = {"seen": "Seen objects", "unseen": "Unseen objects"}

CONDITION_NAMES: tuple[str, ...] = tuple(c.name for c in CONDITIONS)
REMOVALS: tuple[Condition, ...] = tuple(c for c in CONDITIONS if c.removed)
"""The four test-time removals (every condition but ``all``)."""


@dataclass(frozen=True)
class MetricSpec:
    """One metric's table: the subset it is scored on, its heading, unit and display precision.

    ``scale`` multiplies stored values for display (miss rate is stored as a fraction and shown
    in per cent). Lower is better for every metric the report shows.
    """

    name: str
    subset: str
    table: str  # paper table number; "II-b" (miss rate) is ours, placed beside Table II
    title: str
    short: str  # column heading where metrics sit side by side
    unit: str
    digits: int
    scale: float = 1.0


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("chamfer_mm", "all_contact", "II",
               "Chamfer distance (mm) of contact patch estimation on the all contact subset",
               "Chamfer (mm)", "mm", 1),
    MetricSpec("point_mm", "single_contact", "III",
               "Distance (mm) of contact point estimation on the single contact subset",
               "Point (mm)", "mm", 1),
    MetricSpec("noncontact_mae", "no_contact", "IV",
               "Mean absolute error of non-contact affordance on the no contact subset",
               "No-contact MAE", "", 3),
    MetricSpec("miss_rate", "all_contact", "II-b",
               "Miss rate (%): share of contact frames with an empty predicted patch, "
               "all contact subset", "Miss rate (%)", "%", 1, scale=100.0),
)
assert tuple(m.name for m in METRICS) == METRIC_NAMES  # one spec per metric, in order
assert all(m.subset in SUBSETS for m in METRICS)

# The visual baseline has no force-torque or tactile input, so removing them changes nothing:
# the paper prints "-" there. E2E regression predicts points, not an affordance map, so it has
# no no-contact MAE (the paper omits its row). Miss rate follows the same cells as Chamfer.
_VISUAL_INPUTS = frozenset({"points", "rotation"})


def not_applicable(method: str, condition: str, metric: str | None = None) -> bool:
    """Whether a cell is undefined by design (shown as "–", never as missing data)."""
    if method == "visual":
        removed = next(c.removed for c in CONDITIONS if c.name == condition)
        if any(m not in _VISUAL_INPUTS for m in removed):
            return True
    # E2E regresses L points: no map to score against -1, and its patch is never empty.
    return method == "e2e" and metric in ("noncontact_mae", "miss_rate")


def method_label(method: str) -> str:
    """Display name of a method; an unknown method is shown by its raw name."""
    return METHOD_LABELS.get(method, method)


def method_order(methods: set[str] | list[str] | tuple[str, ...]) -> list[str]:
    """Known methods in the paper's order, then unknown ones alphabetically."""
    present = set(methods)
    return [m for m in METHODS if m in present] + sorted(present - set(METHODS))


def condition_label(condition: str) -> str:
    """The paper's column heading of a condition (``FT & Tac``)."""
    return next(c.label for c in CONDITIONS if c.name == condition)


def condition_heading(condition: str, capital: bool = False) -> str:
    """A condition's short heading: ``All``, or the modality removed (``no FT & Tac``)."""
    if condition == "all":
        return "All"
    return f"{'No' if capital else 'no'} {condition_label(condition)}"


def metric_spec(name: str) -> MetricSpec:
    """The spec of metric ``name``."""
    return next(m for m in METRICS if m.name == name)
