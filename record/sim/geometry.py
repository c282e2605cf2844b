"""Rigid bodies of the simulated rig: unions of convex parts, in metres.

Every part is a convex polytope given by its vertices (boxes, cylinders and frusta as polygonal
prisms, extruded convex polygons, pyramids, tessellated spheres), so one code path builds its
triangle mesh, volume, centroid and half-space equations. A :class:`Body` adds what the physics
needs: mass and centre of mass, the convex hull of all parts (the support features that can
touch a plane) and dense surface samples (the exact contact regions, non-convex bodies
included).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

__all__ = [
    "Body",
    "Part",
    "box",
    "cylinder",
    "prism",
    "pyramid",
    "regular_polygon",
    "sphere",
]

SAMPLE_SPACING = 0.0015
"""Spacing of surface samples, metres: finer than the depth camera, coarser than noise."""


@dataclass(frozen=True)
class Part:
    """A convex polytope: mesh, outward half-spaces ``a . x + b <= 0``, volume and centroid."""

    vertices: np.ndarray  # (V, 3)
    triangles: np.ndarray  # (T, 3) outward-oriented
    equations: np.ndarray  # (F, 4) unit normals and offsets
    volume: float
    centroid: np.ndarray  # (3,)

    @classmethod
    def from_points(cls, points: np.ndarray) -> Part:
        """The convex hull of ``points`` (N, 3) as a part."""
        hull = ConvexHull(points)
        verts = hull.points[hull.vertices]
        remap = np.full(len(hull.points), -1)
        remap[hull.vertices] = np.arange(len(hull.vertices))
        tris = remap[hull.simplices]
        # Orient every triangle so its normal agrees with the hull facet's outward normal.
        a, b, c = (verts[tris[:, i]] for i in range(3))
        flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
        tris[flip] = tris[flip][:, ::-1]
        inner = verts.mean(axis=0)
        tets = np.einsum("ij,ij->i", a - inner, np.cross(b - inner, c - inner)) / 6.0
        centroid = inner + (np.abs(tets)[:, None] * (a + b + c - 3 * inner)).sum(0) / (
            4.0 * hull.volume)
        return cls(verts, tris.astype(np.int32), _unique_planes(hull.equations),
                   float(hull.volume), centroid)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which of ``points`` (N, 3) lie inside, deeper than ``margin`` metres, (N,) bool."""
        dist = points @ self.equations[:, :3].T + self.equations[:, 3]  # (N, F)
        return (dist < -margin).all(axis=1)


def _unique_planes(equations: np.ndarray) -> np.ndarray:
    rounded = np.round(equations, 6)
    _, idx = np.unique(rounded, axis=0, return_index=True)
    return equations[np.sort(idx)]


def box(size: tuple[float, float, float], center: tuple[float, float, float] = (0, 0, 0)) -> Part:
    """An axis-aligned box of edge lengths ``size`` centred at ``center``."""
    corners = np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T
    return Part.from_points(corners * np.asarray(size) + np.asarray(center))


def cylinder(radius: float, height: float, center: tuple[float, float, float] = (0, 0, 0),
             radius_bottom: float | None = None, axis: int = 2, segments: int = 32) -> Part:
    """A polygonal cylinder (or frustum when ``radius_bottom`` differs) along ``axis``."""
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    rings = []
    for r, h in ((radius, 0.5 * height), (radius_bottom or radius, -0.5 * height)):
        ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.full_like(ang, h)], axis=1)
        rings.append(ring)
    pts = np.roll(np.concatenate(rings), shift=axis - 2, axis=1)
    return Part.from_points(pts + np.asarray(center))


def prism(polygon: np.ndarray, length: float, center: tuple[float, float, float] = (0, 0, 0),
          axis: int = 2) -> Part:
    """A convex polygon (K, 2) extruded by ``length`` along ``axis``, centred at ``center``."""
    polygon = np.asarray(polygon, dtype=float)
    caps = [np.column_stack([polygon, np.full(len(polygon), z)])
            for z in (-0.5 * length, 0.5 * length)]
    pts = np.roll(np.concatenate(caps), shift=axis - 2, axis=1)
    return Part.from_points(pts + np.asarray(center))


def regular_polygon(circumradius: float, sides: int) -> np.ndarray:
    """Vertices (sides, 2) of a regular polygon."""
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False) + np.pi / sides
    return circumradius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def pyramid(base: float, height: float, center: tuple[float, float, float] = (0, 0, 0),
            apex_down: bool = True) -> Part:
    """A square pyramid; ``center`` is the centre of its base."""
    h = -height if apex_down else height
    corners = [(sx * base / 2, sy * base / 2, 0.0) for sx in (-1, 1) for sy in (-1, 1)]
    return Part.from_points(np.array([*corners, (0.0, 0.0, h)]) + np.asarray(center))


def sphere(radius: float, center: tuple[float, float, float] = (0, 0, 0), rings: int = 8,
           segments: int = 14) -> Part:
    """A tessellated sphere."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pts = radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)
    return Part.from_points(pts.reshape(-1, 3) + np.asarray(center))


class Body:
    """A rigid body made of convex parts of one material (``density`` in kg/m^3)."""

    def __init__(self, name: str, parts: list[Part], density: float = 1000.0):
        self.name = name
        self.parts = parts
        volumes = np.array([p.volume for p in parts])
        self.mass = float(density * volumes.sum())
        self.com = (volumes[:, None] * np.array([p.centroid for p in parts])).sum(0) / volumes.sum()

    @functools.cached_property
    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """All parts' triangles as one mesh: vertices (V, 3), triangles (T, 3)."""
        verts, tris, offset = [], [], 0
        for p in self.parts:
            verts.append(p.vertices)
            tris.append(p.triangles + offset)
            offset += len(p.vertices)
        return np.concatenate(verts), np.concatenate(tris)

    @functools.cached_property
    def hull(self) -> ConvexHull:
        """Convex hull of the body: only its features can touch a plane."""
        return ConvexHull(np.concatenate([p.vertices for p in self.parts]))

    @functools.cached_property
    def surface(self) -> np.ndarray:
        """Dense samples (S, 3) of the body's outer surface, vertices and edges included."""
        pts = np.concatenate([_sample_part_surface(p) for p in self.parts])
        inside = np.zeros(len(pts), dtype=bool)
        for p in self.parts:
            # A sample buried in another part is not on the union's surface.
            inside |= p.contains(pts, margin=2e-4)
        return pts[~inside]

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which ``points`` (N, 3) lie inside any part deeper than ``margin``, (N,) bool."""
        out = np.zeros(len(points), dtype=bool)
        for p in self.parts:
            out |= p.contains(points, margin)
        return out

    def extent(self) -> np.ndarray:
        """Axis-aligned size (3,) of the body."""
        v = self.mesh[0]
        return v.max(0) - v.min(0)


def _sample_part_surface(part: Part) -> np.ndarray:
    """Vertices, points along every edge and a grid over every triangle of ``part``."""
    v, t = part.vertices, part.triangles
    out = [v]
    pairs = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    edges = np.unique(np.sort(pairs, axis=1), axis=0)
    for i, j in edges:
        n = max(int(np.linalg.norm(v[j] - v[i]) / SAMPLE_SPACING), 1)
        s = np.linspace(0, 1, n + 1)[1:-1, None]
        out.append(v[i] + s * (v[j] - v[i]))
    for a, b, c in v[t]:
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a))
        n = int(np.sqrt(2 * area) / SAMPLE_SPACING) + 1
        i, j = np.meshgrid(np.arange(1, n), np.arange(1, n), indexing="ij")
        keep = (i + j) < n
        u, w = i[keep] / n, j[keep] / n
        out.append(a + u[:, None] * (b - a) + w[:, None] * (c - a))
    return np.concatenate(out)
