"""Time synchronisation to the point-cloud stamps: nearest sample within a tolerance.

Stamps are the sensors' own header stamps (ns since the epoch), or the MCAP log time where a
sender left the stamp at zero. Each stream is ordered by stamp first: a message that arrives
after a later-stamped one (late, out of order) is put back in place, a repeated stamp is
dropped, and both are counted. A frame takes, per stream, the sample whose stamp is nearest to
the cloud's (the earlier one on a tie) if it lies within the tolerance; otherwise the stream is
null for that frame, never held from an earlier frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["effective_stamps", "gaps", "nearest", "stamp_order"]


def effective_stamps(header_ns: np.ndarray, log_ns: np.ndarray) -> np.ndarray:
    """Header stamps, with the log time where the header stamp is zero (both (S,) int64)."""
    return np.where(header_ns != 0, header_ns, log_ns).astype(np.int64)


def stamp_order(stamps: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices that put messages (given in log-time order) in stamp order, repeated stamps
    removed; and how many messages were out of order or repeated."""
    if len(stamps) == 0:
        return np.zeros(0, np.int64), 0
    running_max = np.maximum.accumulate(stamps)
    late = int((stamps[1:] <= running_max[:-1]).sum())
    order = np.argsort(stamps, kind="stable")
    _, first = np.unique(stamps[order], return_index=True)
    return order[first], late


def nearest(reference: np.ndarray, stamps: np.ndarray,
            tolerance_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each reference stamp (F,), the index of the nearest of the sorted ``stamps`` (S,),
    its skew (sample minus reference, ns) and whether it lies within ``tolerance_ns``."""
    f = len(reference)
    if len(stamps) == 0:
        return np.zeros(f, np.int64), np.zeros(f, np.int64), np.zeros(f, bool)
    right = np.clip(np.searchsorted(stamps, reference), 0, len(stamps) - 1)
    left = np.clip(right - 1, 0, len(stamps) - 1)
    d_left = np.abs(stamps[left] - reference)
    d_right = np.abs(stamps[right] - reference)
    idx = np.where(d_left <= d_right, left, right)
    skew = stamps[idx] - reference
    return idx, skew, np.abs(skew) <= tolerance_ns


def gaps(reference: np.ndarray, period_ns: float) -> int:
    """Frames missing between consecutive sorted reference stamps (a gap of k periods lacks
    k - 1 frames); drops before the first or after the last frame cannot be seen."""
    if len(reference) < 2:
        return 0
    periods = np.rint(np.diff(reference) / period_ns).astype(np.int64)
    return int(np.clip(periods - 1, 0, None).sum())
