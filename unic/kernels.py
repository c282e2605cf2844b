"""Compiled CPU kernels of the deployment path (numba).

The point encoder's cells come from 16 sequential farthest-point steps and a Voronoi
assignment. In an ONNX graph each step is about ten small operators in sequence, and the cells
were a third of the frame's time; compiled here as one loop they take about 25 µs. The ONNX
backend of :mod:`unic.infer` runs this kernel before the graph and gives it the cells'
membership; training and the eager reference keep the torch code
(:func:`unic.model.group_points`), whose cells this kernel reproduces exactly (tested).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["cell_members"]


def cell_members(points: np.ndarray, mean: np.ndarray, std: np.ndarray,
                 groups: int) -> np.ndarray:
    """The membership (B, ``groups``, M) float32 (1 where point m is in cell g) of the cells of
    the clouds ``points`` (B, M, 3) float32, normalised by ``(x - mean) / std``: the cells
    :func:`unic.model.group_points` makes of the normalised clouds (the Voronoi cells of
    ``groups`` farthest-point-sampled centres).

    The same float32 operations in the same order as the torch code, so the same centres and
    cells; ties go to the first index, as torch's ``argmax`` and ``argmin`` break them. The
    centroid's sum runs in float64 and is rounded once: torch's float32 mean is that value but
    in ulp-level cases.
    """
    members = np.zeros((points.shape[0], groups, points.shape[1]), np.float32)
    _cells(np.ascontiguousarray(points, np.float32), np.asarray(mean, np.float32),
           np.asarray(std, np.float32), members)
    return members


@numba.njit(cache=True, nogil=True)
def _cells(points: np.ndarray, mean: np.ndarray, std: np.ndarray,
           members: np.ndarray) -> None:
    B, groups, M = members.shape
    # One array per coordinate, and the minimum and the argmax in separate loops: the
    # distance loop then vectorises (25 µs a cloud, against 32 with both in one loop).
    px, py, pz = np.empty(M, np.float32), np.empty(M, np.float32), np.empty(M, np.float32)
    nearest = np.empty(M, np.float32)  # the squared distance to the nearest chosen centre
    cell = np.empty(M, np.int64)  # the index of that centre
    for b in range(B):
        tx = ty = tz = 0.0
        for j in range(M):
            px[j] = (points[b, j, 0] - mean[0]) / std[0]
            py[j] = (points[b, j, 1] - mean[1]) / std[1]
            pz[j] = (points[b, j, 2] - mean[2]) / std[2]
            tx, ty, tz = tx + px[j], ty + py[j], tz + pz[j]
        x0, y0, z0 = np.float32(tx / M), np.float32(ty / M), np.float32(tz / M)  # centroid
        for j in range(M):  # x, y, z summed in that order, as torch sums them
            dx, dy, dz = px[j] - x0, py[j] - y0, pz[j] - z0
            nearest[j] = dx * dx + dy * dy + dz * dz
        pick = _first_argmax(nearest)  # the first centre: the point farthest from the centroid
        nearest[:] = np.inf
        for g in range(groups):
            x0, y0, z0 = px[pick], py[pick], pz[pick]
            for j in range(M):  # a point moves to centre g only if g is strictly nearer
                dx, dy, dz = px[j] - x0, py[j] - y0, pz[j] - z0
                d = dx * dx + dy * dy + dz * dz
                closer = d < nearest[j]
                nearest[j] = d if closer else nearest[j]
                cell[j] = g if closer else cell[j]
            pick = _first_argmax(nearest)  # the next: the point farthest from those chosen
        for j in range(M):
            members[b, cell[j], j] = 1.0


@numba.njit(cache=True, nogil=True)
def _first_argmax(a: np.ndarray) -> int:
    """The index of the first maximum of ``a``, as ``torch.argmax`` picks it."""
    pick, best = 0, a[0]
    for j in range(1, a.shape[0]):
        if a[j] > best:
            pick, best = j, a[j]
    return pick
