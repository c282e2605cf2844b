"""A GelSight-Mini-like gel pad: the grasped object's contact footprint and the marker field.

The gel is a thin elastomer layer (thickness h, Young's modulus E, incompressible: shear
modulus G = E / 3) on a rigid backing, with a grid of markers on its surface. What it shows is
the contact footprint: the part of the object's surface pressed into it.

1. **Footprint** (per episode, the grasp is rigid): rays from the pad plane towards the object
   (its mesh at its grasp pose) give, per cell of a fine grid over the pad, how far the
   object's surface lies behind the point that touches the gel first (``depth``).
2. **Pressure** (per frame): the thin layer is a Winkler foundation, p = (E / h) x indentation
   (Johnson, *Contact Mechanics*, 1985, sec. 9.2; the standard thin-layer limit). The pad
   closes onto the object until the pressure integrates to the pad's normal load: the
   footprint's shape, position and orientation, and how the pressure spreads over it, follow
   from the object's geometry and its pose in the hand.
3. **Traction** (per frame): a rigid tangential motion of the object over a thin layer bonded
   to a rigid backing gives a uniform shear stress G u / h where it sticks, whatever the
   pressure; the pad's shear force and twist are carried that way, and where the stress
   exceeds the Coulomb limit mu p (the low-pressure edges of the footprint first) the cell
   slips and carries mu p; the rest is shared again by the cells that stick (partial slip,
   the thin-layer analogue of Cattaneo-Mindlin; gross slip once every cell slips).
4. **Markers**: the surface moves by h t / (G A) under a cell's traction t (area A), spread
   over the neighbourhood by a Gaussian kernel of the layer's thickness scale; the
   indentation pushes markers outward around every pressed cell (FOTS's dilation term, Zhao
   et al., RA-L 2024, eq. 2: sum over contact points of depth x (M - C) x exp(-|M - C|^2 / 2 s^2)).
   The superposition of per-cell kernels follows Taxim's marker model (Si and Yuan, RA-L
   2022).

Lengths in millimetres and forces in newtons unless named otherwise; pad image axes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from store.contract import TACTILE_GRID

__all__ = ["Footprint", "GelParams", "footprint", "indentation", "marker_field", "marker_grid",
           "pressure", "traction"]


@dataclass(frozen=True)
class GelParams:
    """The gel and its marker tracking (GelSight Mini: 7 x 9 markers, about 2 mm apart).

    ``thickness`` (mm) and ``modulus`` (Young's, N/mm^2 = MPa) set the layer's normal
    (E / h) and shear (E / 3h) stiffness; GelSight-style gels are soft silicones (Shore 00-50 to
    A-15, about 0.1 to 0.6 MPa) 1.5 to 4 mm thick: 0.5 MPa (a Shore A-15 silicone such as
    Smooth-On Solaris) and 2.5 mm here. The indentation stops at ``bottom`` x the thickness
    (the rigid backing takes the rest of the load). ``friction`` is the gel-object Coulomb
    coefficient (silicone grips). ``spread`` (mm) is the width of a cell's marker-motion kernel,
    ``dilation`` the FOTS dilation gain (dimensionless) and ``max_shift`` (mm) where a marker's
    motion saturates (FOTS's clip of the shear motion; about half the marker pitch, beyond
    which the gel no longer deforms linearly and the tracker loses markers). Tracking:
    ``noise`` (mm, white, per marker and frame), ``gain`` (relative std of a per-frame scale
    of the whole field: illumination changes bias the marker centroids), ``drift`` (mm per
    square-root second, a random walk of the reference marker positions: gel creep and
    relaxation).
    """

    spacing: float = 2.1
    cell: float = 0.5
    thickness: float = 2.5
    modulus: float = 0.5
    friction: float = 1.0
    spread: float = 1.5
    dilation: float = 0.6
    bottom: float = 0.8
    max_shift: float = 1.0
    reach: float = 3.0  # mm behind the first-touching point that can still be pressed
    noise: float = 0.01
    gain: float = 0.02
    drift: float = 0.004

    def __post_init__(self) -> None:
        for name in ("spacing", "cell", "thickness", "modulus", "spread", "reach", "bottom",
                     "max_shift"):
            if getattr(self, name) <= 0:
                raise ValueError(f"tactile.{name} must be positive")
        if self.friction <= 0 or min(self.noise, self.gain, self.drift, self.dilation) < 0:
            raise ValueError("tactile friction must be positive; noise, gain, drift and "
                             "dilation >= 0")


@dataclass(frozen=True, eq=False)  # identity: arrays, and a per-footprint cache
class Footprint:
    """The cells of a pad the object can press: centres (K, 2) mm in the pad's image axes and
    ``depth`` (K,) mm, how far behind the first-touching point the object's surface lies.

    ``kernels(params)`` are each marker's weights on the cells (fixed per footprint, so made
    once and reused for every frame)."""

    cells: np.ndarray
    depth: np.ndarray
    area: float  # mm^2 per cell

    def __len__(self) -> int:
        return len(self.depth)

    @functools.cache  # noqa: B019 (a footprint lives as long as its episode)
    def kernels(self, params: GelParams) -> tuple[np.ndarray, np.ndarray]:
        """The markers' Gaussian weights on the cells (P, K), 1/mm^2, and the markers'
        offsets from the cells in kernel widths (P, K, 2)."""
        markers = marker_grid(params.spacing).reshape(-1, 2)  # (P, 2)
        rel = markers[:, None, :] - self.cells[None]  # (P, K, 2)
        w = params.spread
        kernel = np.exp(-(rel**2).sum(-1) / (2 * w**2)) / (2 * np.pi * w**2)  # (P, K)
        return kernel, rel / w


def marker_grid(spacing: float) -> np.ndarray:
    """Rest positions (H, W, 2) of the markers in the pad's image axes, mm, centred."""
    rows, cols = TACTILE_GRID
    y, x = np.meshgrid((np.arange(rows) - (rows - 1) / 2) * spacing,
                       (np.arange(cols) - (cols - 1) / 2) * spacing, indexing="ij")
    return np.stack([x, y], axis=-1)


def footprint(cells: np.ndarray, surface: np.ndarray, params: GelParams) -> Footprint:
    """The footprint from the object's surface height over a grid of the pad.

    ``cells`` (N, 2) mm are the grid's cell centres and ``surface`` (N,) mm how far the object's
    surface stands out towards the gel there (NaN: no surface under the cell). The cell where
    it stands out most touches first.
    """
    ok = np.isfinite(surface)
    depth = np.nanmax(surface) - surface if ok.any() else surface
    keep = ok & (depth <= params.reach)
    return Footprint(cells[keep], depth[keep], params.cell**2)


def indentation(fp: Footprint, load: float, params: GelParams) -> np.ndarray:
    """Per-cell indentation (K,) mm when the pad presses the object with ``load`` N: the
    Winkler layer's depth solved so that its forces sum to the load, at most ``bottom`` x the
    thickness (where the rigid backing is reached)."""
    if len(fp) == 0 or load <= 0:
        return np.zeros(len(fp))
    k = params.modulus / params.thickness * fp.area  # N per mm of indentation, per cell
    d = np.sort(fp.depth)
    csum = np.cumsum(d)
    j = np.arange(1, len(d) + 1)
    indent = (load / k + csum) / j  # the indentation if exactly the j shallowest cells touch
    nxt = np.append(d[1:], np.inf)
    first = int(np.argmax(indent <= nxt))  # the first j consistent with its own contact set
    deepest = min(float(indent[first]), params.bottom * params.thickness)
    return np.clip(deepest - fp.depth, 0.0, None)


def pressure(fp: Footprint, load: float, params: GelParams) -> np.ndarray:
    """Per-cell normal force (K,) N summing to ``load``: proportional to the indentation (the
    Winkler layer; once the backing is reached, it carries the rest in the same shape)."""
    indent = indentation(fp, load, params)
    total = indent.sum()
    return load * indent / total if total > 0 else indent


def traction(fp: Footprint, force: np.ndarray, shear: np.ndarray, twist: float,
             params: GelParams, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell tangential force (K, 2) N carrying the pad's ``shear`` (2,) N and ``twist``
    (N*mm about the pad normal), and which pressed cells slip (K,) bool (a cell without
    pressure carries nothing and is never counted as slipping).

    Sticking cells carry a uniform shear stress plus a rigid twist about their centroid; a cell
    whose stress exceeds ``friction`` x its pressure slips and carries that limit along its
    stick direction, and the remaining load is shared by the cells that still stick.
    """
    t = np.zeros((len(fp), 2))
    touching = force > 0
    slip = ~touching
    cap = params.friction * force
    for _ in range(iterations):
        stick = ~slip
        if not stick.any():
            break
        rest_f = shear - t[slip].sum(0)
        c_slip = fp.cells[slip]
        rest_t = twist - _cross(c_slip, t[slip]).sum()
        c = fp.cells[stick].mean(0)
        rel = fp.cells[stick] - c  # (S, 2)
        polar = (rel**2).sum()
        # the centroid's own moment: the uniform part acts at c
        rest_t = rest_t - _cross(c[None], rest_f[None]).sum()
        trial = rest_f / stick.sum() + (rest_t / polar if polar > 0 else 0.0) * np.stack(
            [-rel[:, 1], rel[:, 0]], 1)
        t[stick] = trial
        over = stick & (np.linalg.norm(t, axis=1) > cap)
        if not over.any():
            break
        norm = np.linalg.norm(t[over], axis=1, keepdims=True)
        t[over] *= cap[over, None] / norm
        slip = slip | over
    return t, slip & touching


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-D vectors (rows)."""
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def marker_field(fp: Footprint, indent: np.ndarray, tangential: np.ndarray,
                 params: GelParams) -> np.ndarray:
    """Noise-free marker displacement (H, W, 2) mm from per-cell indentation (K,) mm and
    tangential forces (K, 2) N: the traction's shear displacement spread by the kernel, plus
    the FOTS dilation of every indented cell, saturating smoothly at ``max_shift``."""
    if len(fp) == 0:
        return np.zeros((*TACTILE_GRID, 2))
    kernel, rel = fp.kernels(params)  # (P, K), (P, K, 2)
    compliance = 3.0 * params.thickness / params.modulus  # h / G, mm^3 / N
    shear = compliance * kernel @ tangential  # (P, 2)
    dilation = params.dilation * np.einsum("pk,pkc->pc", kernel * indent * fp.area, rel)
    u = shear + dilation
    size = np.linalg.norm(u, axis=1, keepdims=True)  # (P, 1)
    m = params.max_shift
    scale = np.where(size > 0, m * np.tanh(size / m) / np.maximum(size, 1e-12), 1.0)
    return (u * scale).reshape(*TACTILE_GRID, 2)
