"""Episode-level train/validation splits and the Table I subsets.

Seen-object episodes are split ``train_fraction`` / rest with a seeded shuffle of their sorted
ids, at least one episode on each side when there are two or more; unseen-object episodes are
validation only. Episodes already in a store keep their split: only the newly added ones are
shuffled, and one of them moves side if the store would otherwise lack a train or a seen
validation episode.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["SINGLE_CONTACT_KINDS", "assign_splits", "subset_flags"]

SINGLE_CONTACT_KINDS = ("point", "line", "patch")


def subset_flags(contact_kind: str, contact_surface: str) -> dict[str, bool]:
    """Table I subset membership: any contact; object on the table with one contact kind of
    point, line or patch; no contact."""
    return {
        "all_contact": contact_kind != "none",
        "single_contact": contact_surface == "table" and contact_kind in SINGLE_CONTACT_KINDS,
        "no_contact": contact_kind == "none",
    }


def assign_splits(new: Mapping[str, str], existing: Mapping[str, tuple[str, str]], seed: int,
                  train_fraction: float) -> dict[str, str]:
    """Split of each new episode.

    ``new`` maps episode id -> object set (seen/unseen) of the episodes being added;
    ``existing`` maps episode id -> (object set, split) of those kept from the store.
    """
    splits = {e: "val" for e, s in new.items() if s != "seen"}
    seen = sorted(e for e, s in new.items() if s == "seen")
    order = [seen[i] for i in np.random.default_rng(seed).permutation(len(seen))]
    n_train = round(train_fraction * len(order))
    if len(order) >= 2:
        n_train = min(max(n_train, 1), len(order) - 1)
    splits.update({e: "train" if i < n_train else "val" for i, e in enumerate(order)})
    _balance(order, splits, [s for o, s in existing.values() if o == "seen"])
    return splits


def _balance(order: Sequence[str], splits: dict[str, str], kept: list[str]) -> None:
    """Move one new seen episode across if the whole store would lack a side."""
    if len(order) + len(kept) < 2 or not order:
        return
    sides = [*kept, *(splits[e] for e in order)]
    for side, other in (("train", "val"), ("val", "train")):
        if side not in sides:
            movable = [e for e in order if splits[e] == other]
            if len(movable) > 1 or (movable and kept):
                splits[movable[-1]] = side
