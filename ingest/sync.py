"""Time synchronisation to the point-cloud stamps, one policy per stream.

Stamps are the sensors' own header stamps (ns since the epoch), or the MCAP log time where a
sender left the stamp at zero. Each stream is ordered by stamp first: a message that arrives
after a later-stamped one (late, out of order) is put back in place, a repeated stamp is
dropped, and both are counted. A frame then takes, per stream (:func:`resample`):

- ``nearest`` (the default): the sample whose stamp is nearest the cloud's (the earlier one on a
  tie), if it lies within the tolerance;
- ``hold``: the latest sample at or before the cloud's stamp, within the tolerance (a slow
  stream whose value holds until the next sample);
- ``linear``: the linear interpolation between the samples just before and just after, both
  within the tolerance (a stream slower than the camera); an orientation quaternion within
  the values is interpolated by slerp (``scipy.spatial.transform``), never component-wise;
- ``mean``: the mean of the samples within a window centred on the cloud's stamp (a fast
  stream, e.g. 500 Hz force-torque averaged over the camera's period; a quaternion stream's
  signs are first made continuous along the stream, and the mean normalised).

Where a policy finds no sample the stream is null for that frame, never invented.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["POLICIES", "effective_stamps", "gaps", "measured_rate", "nearest", "resample",
           "stamp_order"]

POLICIES = ("nearest", "hold", "linear", "mean")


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


def resample(reference: np.ndarray, stamps: np.ndarray, values: np.ndarray, policy: str,
             tolerance_ns: int, window_ns: int, quaternion: slice | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A stream's value at each reference stamp (F,) by ``policy``: values (F, *shape) (any
    where not found), skew (F,) ns (the used sample's stamp, or the samples' mean stamp, minus
    the reference) and found (F,) bool. ``stamps`` (S,) are sorted, ``values`` (S, *shape);
    ``quaternion`` is the slice of a (S, D) value that is a unit quaternion (x, y, z, w)."""
    f = len(reference)
    out = np.zeros((f, *values.shape[1:]), np.float32)
    if len(stamps) == 0:
        return out, np.zeros(f, np.int64), np.zeros(f, bool)
    if policy == "nearest":
        idx, skew, ok = nearest(reference, stamps, tolerance_ns)
        return values[idx].astype(np.float32), skew, ok
    if policy == "hold":
        idx = np.searchsorted(stamps, reference, side="right") - 1  # last at or before
        ok = idx >= 0
        idx = np.clip(idx, 0, None)
        skew = np.where(ok, stamps[idx] - reference, 0)
        ok &= -skew <= tolerance_ns
        return values[idx].astype(np.float32), skew, ok
    if policy == "linear":
        right = np.clip(np.searchsorted(stamps, reference), 0, len(stamps) - 1)
        left = np.clip(right - 1, 0, None)
        exact = stamps[right] == reference
        left = np.where(exact, right, left)
        span = (stamps[right] - stamps[left]).astype(np.float64)
        w = np.where(span > 0, (reference - stamps[left]) / np.where(span > 0, span, 1), 0.0)
        ok = ((stamps[left] <= reference) & (stamps[right] >= reference)
              & (reference - stamps[left] <= tolerance_ns)
              & (stamps[right] - reference <= tolerance_ns))
        w = w.reshape(-1, *([1] * (values.ndim - 1)))
        interp = (1 - w) * values[left] + w * values[right]
        if quaternion is not None and f:
            a = Rotation.from_quat(values[left][:, quaternion])
            turn = (a.inv() * Rotation.from_quat(values[right][:, quaternion])).as_rotvec()
            interp[:, quaternion] = (a * Rotation.from_rotvec(w[:, :1] * turn)).as_quat(
                canonical=True)
        skew = np.where(reference - stamps[left] <= stamps[right] - reference,
                        stamps[left] - reference, stamps[right] - reference)
        return interp.astype(np.float32), np.where(ok, skew, 0), ok
    if policy == "mean":
        lo = np.searchsorted(stamps, reference - window_ns // 2, side="left")
        hi = np.searchsorted(stamps, reference + window_ns // 2, side="right")
        counts = hi - lo
        ok = counts > 0
        values = values.astype(np.float64)
        if quaternion is not None:
            values[:, quaternion] = _continuous_signs(values[:, quaternion])
        csum = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
        # stamps relative to the first: ns since the epoch lose precision in a float64 sum
        tsum = np.concatenate([[0.0], np.cumsum((stamps - stamps[0]).astype(np.float64))])
        n = np.maximum(counts, 1).reshape(-1, *([1] * (values.ndim - 1)))
        mean = (csum[hi] - csum[lo]) / n
        if quaternion is not None and ok.any():  # the normalised mean, then w >= 0
            mean[ok, quaternion] = Rotation.from_quat(mean[ok, quaternion]).as_quat(
                canonical=True)
        centre = (tsum[hi] - tsum[lo]) / np.maximum(counts, 1)  # mean stamp, from the first
        skew = np.where(ok, np.rint(centre) + stamps[0] - reference, 0).astype(np.int64)
        return mean.astype(np.float32), skew, ok
    raise ValueError(f"unknown synchronisation policy {policy!r} (policies: {POLICIES})")


def _continuous_signs(quats: np.ndarray) -> np.ndarray:
    """Unit quaternions (S, 4) in stream order with each sign chosen to lie in the same
    hemisphere as the previous sample's (q and -q are one rotation): their component-wise
    mean is then a rotation between them, not a near-zero vector. Canonical w >= 0 inputs
    flip between -q and q near w = 0 (178 and 182 degrees about x): each sample whose dot
    product with the previous one is negative flips the sign of all that follow it."""
    dots = np.einsum("ij,ij->i", quats[1:], quats[:-1])  # (S - 1,)
    flips = np.concatenate([[0], np.cumsum(dots < 0)])  # (S,)
    return np.where((flips % 2 == 1)[:, None], -quats, quats)


def measured_rate(stamps: np.ndarray) -> float | None:
    """A stream's rate (Hz) from its sorted stamps: samples per second over its span."""
    if len(stamps) < 3 or stamps[-1] <= stamps[0]:
        return None
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
