"""Transforms from ``/tf`` and ``/tf_static``: a pose looked up along the frame tree.

Rigs that publish the end-effector pose only on TF (a ``tf2_msgs/TFMessage`` stream of
``geometry_msgs/TransformStamped``) give it as the chain of transforms from a parent frame (the
robot base) to a child frame (the TCP). :class:`TransformTree` collects every edge of a log's
TF messages; :meth:`TransformTree.lookup` composes the chain at given stamps, interpolating
each moving edge between its samples: spherical linear interpolation of the rotation
(``scipy.spatial.transform.Slerp``) and linear interpolation of the translation. A static edge
(``/tf_static``) holds at every stamp. A stamp outside a moving edge's samples, or farther
than the tolerance from both of its neighbours, has no pose. A transform whose quaternion is
zero or not finite, or whose translation is not finite, is discarded as it is added.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = ["TF_TYPE", "Edge", "TransformTree", "has_direction", "same_frame"]

TF_TYPE = "tf2_msgs/msg/TFMessage"


@dataclass
class Edge:
    """One parent -> child transform over time: stamps (S,) ns, rotation (S,) and translation
    (S, 3) of the child in the parent; ``static`` edges have one sample valid at any time."""

    stamps: np.ndarray
    rotation: Rotation
    translation: np.ndarray
    static: bool

    def at(self, stamps: np.ndarray, tolerance_ns: int) -> tuple[Rotation, np.ndarray,
                                                                 np.ndarray]:
        """Rotation (F,), translation (F, 3) and validity (F,) at ``stamps``."""
        n, s = len(stamps), self.stamps
        if self.static or len(s) == 1:
            last = np.full(n, len(s) - 1)
            ok = np.ones(n, bool) if self.static else np.abs(stamps - s[0]) <= tolerance_ns
            return self.rotation[last], self.translation[last], ok
        right = np.clip(np.searchsorted(s, stamps), 1, len(s) - 1)
        left = right - 1
        ok = ((stamps >= s[0]) & (stamps <= s[-1])
              & (np.minimum(stamps - s[left], s[right] - stamps) <= tolerance_ns))
        t = np.clip(stamps, s[0], s[-1]).astype(np.float64)
        rotation = Slerp(s.astype(np.float64), self.rotation)(t)
        w = ((t - s[left]) / (s[right] - s[left]))[:, None]
        translation = (1 - w) * self.translation[left] + w * self.translation[right]
        return rotation, translation, ok


def has_direction(q: np.ndarray) -> bool:
    """Whether the quaternion ``q`` (4,) is a rotation: a finite norm of at least 1e-9 (a zero
    or non-finite one has no direction to normalise)."""
    norm = np.linalg.norm(q)
    return bool(np.isfinite(norm) and norm >= 1e-9)


class TransformTree:
    """Every TF edge of a log, from its ``tf2_msgs/TFMessage`` messages."""

    def __init__(self) -> None:
        self._samples: dict[tuple[str, str], list[tuple[int, np.ndarray, np.ndarray]]] = (
            defaultdict(list))
        self._static: set[tuple[str, str]] = set()
        self._edges: dict[tuple[str, str], Edge] = {}  # built on demand, per edge
        self._invalid: dict[tuple[str, str], int] = defaultdict(int)  # discarded, per edge

    def add(self, msg: object, static: bool) -> None:
        """Add the transforms of one TFMessage (``static`` for ``/tf_static``); a transform
        with a zero or non-finite quaternion or a non-finite translation is discarded (and
        counted, :meth:`invalid`)."""
        for tr in msg.transforms:  # type: ignore[attr-defined]
            stamp = int(tr.header.stamp.sec) * 1_000_000_000 + int(tr.header.stamp.nanosec)
            key = (_frame(tr.header.frame_id), _frame(tr.child_frame_id))
            q, p = tr.transform.rotation, tr.transform.translation
            quat = np.array([q.x, q.y, q.z, q.w], float)
            position = np.array([p.x, p.y, p.z], float)
            if not (has_direction(quat) and np.isfinite(position).all()):
                self._invalid[key] += 1
                continue
            self._samples[key].append((stamp, quat, position))
            if static:
                self._static.add(key)
            self._edges.pop(key, None)

    def invalid(self, parent: str, child: str) -> int:
        """How many transforms :meth:`add` discarded on the edges from ``parent`` to
        ``child`` (0 where the tree does not connect them)."""
        return sum(self._invalid.get(key, 0) for key, _ in self.path(parent, child) or [])

    def frames(self) -> set[str]:
        """Every frame named by an edge."""
        return {f for key in self._samples for f in key}

    def latest(self, key: tuple[str, str]) -> int | None:
        """The latest stamp of a moving edge (ns); None for a static one."""
        if key in self._static:
            return None
        return max(stamp for stamp, _, _ in self._samples[key])

    def drop_before(self, stamp: int) -> None:
        """Forget the moving edges' samples older than ``stamp`` but the last one before it
        (still needed to interpolate at ``stamp``): what a stream that never ends keeps."""
        for key, samples in self._samples.items():
            if key in self._static or len(samples) < 2:
                continue
            samples.sort(key=lambda x: x[0])
            old = sum(1 for s in samples if s[0] < stamp) - 1
            if old > 0:
                del samples[:old]
                self._edges.pop(key, None)

    def _edge(self, key: tuple[str, str]) -> Edge:
        if key not in self._edges:
            samples = sorted(self._samples[key], key=lambda x: x[0])
            stamps = np.array([x[0] for x in samples], np.int64)
            keep = np.concatenate([[True], np.diff(stamps) > 0])  # repeated stamps: the first
            quats = np.stack([x[1] for x in samples])[keep]
            self._edges[key] = Edge(stamps[keep], Rotation.from_quat(quats),
                                    np.stack([x[2] for x in samples])[keep],
                                    key in self._static)
        return self._edges[key]

    def path(self, parent: str, child: str) -> list[tuple[tuple[str, str], bool]] | None:
        """The edges from ``parent`` to ``child`` (each with whether it is walked forwards),
        or None when the tree does not connect them."""
        parent, child = _frame(parent), _frame(child)
        links: dict[str, list[tuple[str, tuple[str, str], bool]]] = defaultdict(list)
        for a, b in self._samples:
            links[a].append((b, (a, b), True))
            links[b].append((a, (a, b), False))
        seen = {parent: []}
        queue = deque([parent])
        while queue:
            node = queue.popleft()
            if node == child:
                return seen[node]
            for nxt, key, forward in links[node]:
                if nxt not in seen:
                    seen[nxt] = [*seen[node], (key, forward)]
                    queue.append(nxt)
        return None

    def lookup(self, parent: str, child: str, stamps: np.ndarray,
               tolerance_ns: int) -> tuple[Rotation, np.ndarray, np.ndarray] | None:
        """The pose of ``child`` in ``parent`` at ``stamps`` (F,): rotation (F,), translation
        (F, 3) and validity (F,); None when the frames are not connected."""
        path = self.path(parent, child)
        if path is None:
            return None
        n = len(stamps)
        rot, trans, ok = Rotation.identity(n), np.zeros((n, 3)), np.ones(n, bool)
        for key, forward in path:
            r, t, valid = self._edge(key).at(stamps, tolerance_ns)
            if not forward:  # walked child -> parent: the inverse transform
                r = r.inv()
                t = -r.apply(t)
            trans = trans + rot.apply(t)
            rot = rot * r
            ok &= valid
        return rot, trans, ok


def same_frame(a: str, b: str) -> bool:
    """Whether two TF frame names name the same frame (ROS 1's leading slash or not)."""
    return _frame(a) == _frame(b)


def _frame(name: str) -> str:
    """TF frame names with and without ROS 1's leading slash are the same frame."""
    return name.lstrip("/")
