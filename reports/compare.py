"""The comparisons behind the paper's findings, as data (the findings text is written by hand).

Each :class:`Comparison` pits the side a finding expects to be better (lower) against the side
it expects to be worse, for one metric and object set. The same definitions run on our summary
(:func:`comparisons`) and on the paper's numbers (:func:`paper_comparisons`), so the report can
show where our data agrees with the paper.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import polars as pl

from store.schema import METRICS

from .labels import OBJECTS, REMOVALS, condition_heading, method_label, not_applicable
from .paper import paper_value

__all__ = [
    "FINDINGS",
    "Comparison",
    "Side",
    "comparisons",
    "paper_comparisons",
]

_ACCURACY: tuple[str, ...] = tuple(m.name for m in METRICS if m.accuracy)
_LOCATION: tuple[str, ...] = tuple(m.name for m in METRICS if m.kind == "location")
_CONTACT: tuple[str, ...] = tuple(m.name for m in METRICS if m.kind == "contact")
_SUBSET = {m.name: m.subset for m in METRICS}

Lookup = Callable[[str, str, str, str], float | None]
"""(method, objects, condition, metric) -> mean, or None where there is no value."""


@dataclass(frozen=True)
class Side:
    """One side of a comparison: a method under a test-time condition."""

    method: str
    condition: str

    @property
    def label(self) -> str:
        """``UNIC (no Tac)``."""
        return f"{method_label(self.method)} ({condition_heading(self.condition)})"


FINDINGS: dict[str, str] = {
    "multimodal_vs_visual": "multimodal UNIC beats visual-only estimation",
    "masked_vs_unmasked": "under a removal, masked fusion beats the unmasked model",
    "sampling_vs_e2e": "the sampling head beats end-to-end regression",
    "tactile_for_location": "removing tactile hurts contact location more than removing FT",
    "ft_for_contact": "removing FT hurts contact vs no-contact more than removing tactile",
}
"""Finding key -> the claim it tests (from the paper's Results, conclusions 3 to 5)."""


@dataclass(frozen=True)
class Comparison:
    """``better`` is expected to score lower than ``worse`` on ``metric`` for ``objects``."""

    finding: str
    metric: str
    objects: str
    better: Side
    worse: Side
    better_mean: float | None
    worse_mean: float | None

    @property
    def delta(self) -> float | None:
        """worse - better, in the metric's unit; positive when the finding holds."""
        if self.better_mean is None or self.worse_mean is None:
            return None
        return self.worse_mean - self.better_mean

    @property
    def holds(self) -> bool | None:
        """Whether the finding holds here; ``None`` without both values."""
        return None if self.delta is None else self.delta > 0


_Pair = tuple[str, tuple[str, ...], Side, Side]


def _pairs() -> list[_Pair]:
    """(finding, metrics, better, worse) in the order the report lists them."""
    pairs: list[_Pair] = [("multimodal_vs_visual", _ACCURACY, Side("unic", "all"),
                           Side("visual", "all"))]
    pairs += [("masked_vs_unmasked", _ACCURACY, Side("unic", c.name),
               Side("unic_nomask", c.name)) for c in REMOVALS]
    # The like-for-like test of the head is unmasked vs E2E (both without masked fusion);
    # UNIC vs E2E is what the paper's table shows.
    pairs += [("sampling_vs_e2e", _LOCATION, Side(m, "all"), Side("e2e", "all"))
              for m in ("unic_nomask", "unic")]
    pairs += [("tactile_for_location", _LOCATION, Side("unic", "no_wrench"),
               Side("unic", "no_tactile")),
              ("ft_for_contact", _CONTACT, Side("unic", "no_tactile"),
               Side("unic", "no_wrench"))]
    return pairs


def _compare(lookup: Lookup) -> list[Comparison]:
    out = []
    for finding, metrics, better, worse in _pairs():
        for metric in metrics:
            for objects in OBJECTS:
                out.append(Comparison(
                    finding, metric, objects, better, worse,
                    lookup(better.method, objects, better.condition, metric),
                    lookup(worse.method, objects, worse.condition, metric)))
    return out


def _summary_lookup(summary: pl.DataFrame) -> Lookup:
    means: dict[tuple[str, str, str, str], float] = {}
    for row in summary.iter_rows(named=True):
        if row["subset"] != _SUBSET.get(row["metric"]) or not row["n_seeds"]:
            continue
        mean = row["mean"]
        if mean is not None and mean == mean:  # NaN is no data
            means[(row["method"], row["objects"], row["condition"], row["metric"])] = mean

    def lookup(method: str, objects: str, condition: str, metric: str) -> float | None:
        if not_applicable(method, condition, metric):
            return None
        return means.get((method, objects, condition, metric))

    return lookup


def comparisons(summary: pl.DataFrame) -> list[Comparison]:
    """The findings' comparisons on a ``summary.parquet`` frame (each metric on its subset).

    Use ``load_results(folder).summary`` for a checked frame. A comparison with a side that
    has no data keeps ``None`` there and ``holds is None``.
    """
    return _compare(_summary_lookup(summary))


def paper_comparisons() -> list[Comparison]:
    """The same comparisons on the paper's Tables II to IV."""
    return _compare(_paper_lookup)


def _paper_lookup(method: str, objects: str, condition: str, metric: str) -> float | None:
    """A lookup over the paper's numbers."""
    return paper_value(metric, method, objects, condition)
