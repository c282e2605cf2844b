"""A marker tracker for raw GelSight images: marker displacement fields from gel pictures.

The paper's tactile input is the markers' displacement field. Rigs that log the gel camera's
pictures instead (``sensor_msgs/Image`` rgb8 / bgr8 / mono8, or ``CompressedImage``) get it here,
with OpenCV:

1. **Detect** the dark markers of a frame: the gel is lit and textured, the markers are dark
   dots; the local background (a Gaussian blur several markers wide, computed on a shrunk
   picture) minus the image leaves the dots, Otsu's threshold separates them, and each
   connected blob of a plausible size gives a marker at its intensity-weighted centroid
   (sub-pixel); a blob cut by the image border is passed over (its centroid would be pulled
   inwards).
2. **Order** the reference frame's markers (the first frame of the episode, taken as the
   unloaded gel) into the H x W grid: a regular grid (origin and two pitch vectors) is fitted
   to the detections and every grid node takes the nearest detection within half a pitch.
3. **Track** frame to frame: each marker's motion is predicted from its matched neighbours'
   (first from the whole gel's median motion), and it takes the detection nearest the
   prediction within ``max_step_px`` (one detection per marker, by an optimal assignment);
   a marker with none is lost for that frame (NaN), never invented.
4. **Displacement** = position - reference position, in mm (x ``mm_per_px``), in the image's
   axes (x right, y down): the layout of a ``32FC2`` marker image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["MarkerTracker", "Tracked", "detect", "fill_lost", "gray", "order_grid", "track"]


def gray(msg: Any) -> np.ndarray:
    """A gel picture as a (H, W) uint8 grey image: ``sensor_msgs/Image`` (rgb8, bgr8, mono8,
    rgba8, bgra8) or ``sensor_msgs/CompressedImage`` (jpeg, png)."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):  # CompressedImage
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"compressed gel image ({msg.format}) does not decode")
        return img
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}
    if msg.encoding not in channels:
        raise ValueError(f"gel image has encoding {msg.encoding!r}, expected one of "
                         f"{', '.join(channels)}")
    c, h, w, step = channels[msg.encoding], int(msg.height), int(msg.width), int(msg.step)
    if step < w * c or len(msg.data) < step * h:
        raise ValueError(f"gel image data ({len(msg.data)} bytes) is shorter than declared "
                         f"({h} x {w} x {c}, step {step})")
    rows = np.frombuffer(msg.data, np.uint8, count=step * h).reshape(h, step)
    pixels = np.ascontiguousarray(rows[:, : w * c]).reshape(h, w, c)
    if c == 1:
        return pixels[..., 0]
    code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY, "rgba8": cv2.COLOR_RGBA2GRAY,
            "bgra8": cv2.COLOR_BGRA2GRAY}[msg.encoding]
    return cv2.cvtColor(pixels, code)


def detect(image: np.ndarray, marker_px: float) -> np.ndarray:
    """Centroids (N, 2) px (x, y) of the dark markers of a grey image."""
    img = image.astype(np.float32)
    background = _background(img, 2.5 * marker_px)
    dots = np.clip(background - img, 0, None)  # (H, W), dark markers positive
    scaled = cv2.normalize(dots, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    _, mask = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = np.pi * (marker_px / 2) ** 2
    h, w = image.shape
    x, y, bw, bh, size = stats.T
    keep = ((0.25 * area <= size) & (size <= 4.0 * area)
            & (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h))  # one cut by the border: off
    keep[0] = False  # label 0 is the background
    # each blob's intensity-weighted centroid, every blob at once: sums per label over the
    # blobs' pixels
    ys, xs = np.nonzero(labels)
    flat, weight = labels[ys, xs], dots[ys, xs].astype(np.float64)
    total, sx, sy = (np.bincount(flat, weight * v, count) for v in (1.0, xs, ys))
    return np.stack([sx[keep] / total[keep], sy[keep] / total[keep]], 1)


def _background(img: np.ndarray, sigma: float) -> np.ndarray:
    """The lit gel without its markers: a Gaussian blur of ``sigma`` px. It is computed on the
    picture shrunk by area averaging (by up to 4, keeping sigma at least 3.75 shrunk pixels)
    and enlarged back: what such a blur keeps varies over tens of pixels, far slower than the
    shrunk picture can hold, and the blur is some ten times cheaper."""
    shrink = int(np.clip(sigma // 3.75, 1, 4))
    if shrink == 1:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    h, w = img.shape
    small = cv2.resize(img, (max(w // shrink, 1), max(h // shrink, 1)),
                       interpolation=cv2.INTER_AREA)
    blurred = cv2.GaussianBlur(small, (0, 0), sigma * small.shape[1] / w)
    return cv2.resize(blurred, (w, h), interpolation=cv2.INTER_LINEAR)


def order_grid(points: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """The detections (N, 2) ordered as an H x W grid: (H, W, 2) px, NaN at nodes with no
    detection within half a pitch of the fitted regular grid."""
    rows, cols = grid
    if len(points) < 3:
        return np.full((rows, cols, 2), np.nan)
    # pitch: the typical nearest-neighbour distance; axes: the image axes (markers are laid
    # out along them), refined by a least-squares fit of node indices to positions
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    pitch = float(np.median(d.min(1)))
    centre = np.median(points, axis=0)
    ij = np.rint((points - centre) / pitch)  # (N, 2) provisional (column, row) offsets
    design = np.column_stack([np.ones(len(points)), ij])  # (N, 3)
    coef, *_ = np.linalg.lstsq(design, points, rcond=None)  # origin, x pitch, y pitch
    origin, ex, ey = coef
    ci, ri = np.meshgrid(np.arange(cols) - (cols - 1) / 2, np.arange(rows) - (rows - 1) / 2)
    shift = np.rint(np.linalg.lstsq(np.stack([ex, ey], 1), centre - origin, rcond=None)[0])
    nodes = origin + (ci + shift[0])[..., None] * ex + (ri + shift[1])[..., None] * ey
    out = np.full((rows, cols, 2), np.nan)
    dist = np.linalg.norm(nodes.reshape(-1, 1, 2) - points[None], axis=-1)  # (H*W, N)
    r, c = linear_sum_assignment(np.where(dist < pitch / 2, dist, 1e9))
    for node, k in zip(r, c, strict=True):
        if dist[node, k] < pitch / 2:
            out.reshape(-1, 2)[node] = points[k]
    return out


@dataclass(frozen=True)
class Tracked:
    """Displacement (S, H, W, 2) mm of each frame (NaN where a marker was lost) and the number
    of lost markers per frame (S,)."""

    displacement: np.ndarray
    lost: np.ndarray


class MarkerTracker:
    """The markers of one gel followed picture by picture, from an unloaded ``reference``
    (H, W) grey picture: :meth:`step` gives each next picture's displacement field.

    Raises ``ValueError`` when fewer than ``min_found`` of the grid's markers are found in the
    reference (not a marker pattern of this grid).
    """

    def __init__(self, reference: np.ndarray, grid: tuple[int, int], marker_px: float,
                 mm_per_px: float, max_step_px: float, min_found: float) -> None:
        self.reference = order_grid(detect(reference, marker_px), grid)  # (H, W, 2) px
        found = np.isfinite(self.reference[..., 0])
        if found.mean() < min_found:
            raise ValueError(f"gel image: {int(found.sum())} of {found.size} markers found in "
                             f"the reference frame (at least {min_found:.0%} needed; check "
                             "gel.grid and gel.marker_px)")
        self.marker_px, self.mm_per_px, self.max_step_px = marker_px, mm_per_px, max_step_px
        self.near = _neighbours(grid)
        self.adjacent = self.near == 1.0  # one grid step apart
        self.ref = self.reference.reshape(-1, 2)
        self.pitch = _pitch(self.ref)
        self.last = self.ref.copy()  # (P, 2) positions in the previous frame (estimated where lost)
        self.seen = np.isfinite(self.last[:, 0])
        self.velocity = np.zeros_like(self.last)  # (P, 2) px per frame, from the last two frames

    def step(self, image: np.ndarray) -> np.ndarray:
        """The displacement field (H, W, 2) mm of the next grey picture, NaN where a marker
        was lost."""
        guess = self.last + VELOCITY_PRIOR * self.velocity
        now = _plausible(_step(guess, self.seen, detect(image, self.marker_px), self.near,
                               self.max_step_px), self.ref, self.adjacent, MAX_STRAIN * self.pitch)
        now = _unvanished(now, _fill(now, self.ref, self.near), self.adjacent, image.shape,
                          self.max_step_px + self.marker_px)
        moved = np.isfinite(now[:, 0]) & self.seen  # found in both frames
        self.velocity = _spread(np.nan_to_num(now - self.last), moved, self.near, np.zeros(2))
        self.last, self.seen = _fill(now, self.ref, self.near), np.isfinite(now[:, 0])
        return self.field(now.reshape(self.reference.shape))

    def field(self, positions: np.ndarray) -> np.ndarray:
        """Marker ``positions`` (H, W, 2) px as a displacement field (H, W, 2) float32 mm."""
        return ((positions - self.reference) * self.mm_per_px).astype(np.float32)


def track(images: Sequence[np.ndarray], grid: tuple[int, int], marker_px: float,
          mm_per_px: float, max_step_px: float, min_found: float) -> Tracked:
    """Track the markers of grey ``images`` (the first one the unloaded reference) with a
    :class:`MarkerTracker`; raises its ``ValueError``."""
    tracker = MarkerTracker(images[0], grid, marker_px, mm_per_px, max_step_px, min_found)
    displacement = np.stack([tracker.field(tracker.reference)]
                            + [tracker.step(image) for image in images[1:]])  # (S, H, W, 2)
    lost = (~np.isfinite(displacement[..., 0])).reshape(len(images), -1).sum(1)
    return Tracked(displacement, lost)


VELOCITY_PRIOR = 0.5
"""Share of each marker's last motion expected again in the next frame (a damped constant
velocity: a load cycle turns round, an impact does not repeat)."""
MAX_STRAIN = 0.75
"""Two adjacent markers' displacements differ by less than this share of the pitch: the gel
shears, it does not tear. A match that breaks it is a swap with a neighbour."""


def _pitch(ref: np.ndarray) -> float:
    """The reference grid's marker pitch (px): the median nearest-neighbour distance."""
    pts = ref[np.isfinite(ref[:, 0])]
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(1)))


def _plausible(now: np.ndarray, ref: np.ndarray, adjacent: np.ndarray,
               limit: float) -> np.ndarray:
    """``now`` with the matches that tear the gel removed: while some adjacent pair's
    displacements differ by more than ``limit`` px, the marker in most such pairs is lost."""
    now = now.copy()
    while True:
        disp = now - ref  # (P, 2), NaN where lost
        gap = np.linalg.norm(disp[:, None] - disp[None], axis=-1)  # (P, P)
        torn = adjacent & (np.nan_to_num(gap, nan=0.0) > limit)
        if not torn.any():
            return now
        counts = torn.sum(1)
        worst = np.flatnonzero(counts == counts.max())
        now[worst[np.argmax(np.where(torn[worst], gap[worst], 0).max(1))]] = np.nan


def _unvanished(now: np.ndarray, where: np.ndarray, adjacent: np.ndarray,
                shape: tuple[int, ...], margin: float) -> np.ndarray:
    """``now`` without the matches next to a marker that vanished inside the picture.

    A marker can leave the picture at its border, not inside it: one unmatched while its
    estimated position ``where`` lies ``margin`` px or more inside means a neighbour took its
    detection (a jump of most of a pitch aliases onto the next marker). Its adjacent markers
    are lost for this frame rather than risk the swap.
    """
    h, w = shape[:2]
    x, y = where[:, 0], where[:, 1]
    inside = (x >= margin) & (x <= w - 1 - margin) & (y >= margin) & (y <= h - 1 - margin)
    vanished = ~np.isfinite(now[:, 0]) & inside
    if not vanished.any():
        return now
    out = now.copy()
    out[adjacent[vanished].any(0)] = np.nan
    return out


def fill_lost(displacement: np.ndarray, max_share: float) -> tuple[np.ndarray, int]:
    """Fill the lost markers (NaN) of each frame (S, H, W, 2) with the weighted mean of their
    found neighbours' displacement, in frames where at most ``max_share`` of the markers are
    lost; frames with more keep their NaN. Returns the field and how many markers were filled.

    The tracker never fills (a lost marker is reported); this is ingest's documented choice
    for the model's full grid (``gel.fill_lost``): a marker out of view at the border would
    otherwise cost the pad's whole sample in every frame.
    """
    s, h, w, _ = displacement.shape
    near = _neighbours((h, w))
    out = displacement.reshape(s, h * w, 2).copy()
    filled = 0
    for frame in out:
        found = np.isfinite(frame[:, 0])
        lost = int((~found).sum())
        if not lost or lost > max_share * h * w or not found.any():
            continue
        spread = _spread(np.nan_to_num(frame), found, near, np.full(2, np.nan))
        frame[~found] = spread[~found]
        filled += int(np.isfinite(spread[~found, 0]).sum())
    return out.reshape(displacement.shape), filled


def _neighbours(grid: tuple[int, int], reach: int = 2) -> np.ndarray:
    """(P, P) weights of each marker's neighbours within ``reach`` grid steps: the inverse
    square of their grid distance (0 for itself and beyond ``reach``)."""
    r, c = np.divmod(np.arange(grid[0] * grid[1]), grid[1])
    steps = np.maximum(np.abs(r[:, None] - r[None]), np.abs(c[:, None] - c[None]))
    return np.where((steps > 0) & (steps <= reach), 1.0 / np.maximum(steps, 1) ** 2, 0.0)


def _spread(values: np.ndarray, known: np.ndarray, near: np.ndarray,
            fallback: np.ndarray) -> np.ndarray:
    """(P, 2) ``values`` where ``known``, else the weighted mean of the known neighbours'
    (``fallback`` where a marker has none)."""
    w = near[:, known]  # (P, K)
    total = w.sum(1, keepdims=True)
    mean = (w @ values[known]) / np.maximum(total, 1e-12)
    guess = np.where(total > 0, mean, fallback)
    return np.where(known[:, None], values, guess)


def _fill(now: np.ndarray, ref: np.ndarray, near: np.ndarray) -> np.ndarray:
    """This frame's positions, a lost marker's estimated from its neighbours' displacement
    from the reference (so its next search starts where it should be, not where it was)."""
    found = np.isfinite(now[:, 0])
    if not found.any():
        return ref.copy()
    disp = _spread(np.nan_to_num(now - ref), found, near, np.median((now - ref)[found], 0))
    return ref + disp


def _step(last: np.ndarray, seen: np.ndarray, points: np.ndarray, near: np.ndarray,
          max_step: float) -> np.ndarray:
    """Positions (P, 2) of the markers at ``last`` in the previous frame (``seen``: found
    there, else estimated) among this frame's detections ``points`` (N, 2); NaN where none
    lies within ``max_step`` of the prediction.

    The gel moves smoothly, so a marker's motion is predicted from the motion of the markers
    already matched around it (in the first round, from the median motion of all markers to
    their nearest detection: a whole-gel shift larger than ``max_step`` is still followed).
    Each round matches the still unmatched markers to the unused detections by an optimal
    assignment within ``max_step`` of their predictions.
    """
    now = np.full_like(last, np.nan)
    if not len(points):
        return now
    known = np.isfinite(last[:, 0])  # markers missing from the reference never are
    d = np.linalg.norm(last[known, None] - points[None], axis=-1)  # (K, N)
    shift = np.median(points[d.argmin(1)] - last[known], axis=0)  # (2,) whole-gel motion
    for _ in range(3):
        open_ = ~np.isfinite(now[:, 0])
        free = np.ones(len(points), bool)
        free[_used(now, points)] = False
        if not open_.any() or not free.any():
            break
        done = ~open_
        motion = _spread(np.nan_to_num(now - last), done, near, shift) if done.any() else (
            np.broadcast_to(shift, last.shape))
        pred = np.where(done[:, None], now, last + motion)  # (P, 2) every marker's
        rows, cols = np.nonzero(open_)[0], np.nonzero(free)[0]
        dist = np.linalg.norm(pred[rows][:, None] - points[cols][None], axis=-1)
        r, c = linear_sum_assignment(np.where(dist <= max_step, dist, 1e9))
        # a detection within reach of two markers' predictions is ambiguous (one of them may
        # be out of view): taking it could swap them, so both wait for a clearer frame. A
        # marker coming back into view (lost in the last frame: its prediction is only an
        # estimate) is taken back closer to it, and with no other prediction twice as near.
        back = ~seen[rows[r]]
        gate = np.where(back, max_step / 2, max_step)
        radius = np.where(back, 2 * max_step, max_step)
        others = np.linalg.norm(pred[:, None] - points[cols[c]][None], axis=-1) <= radius
        keep = (dist[r, c] <= gate) & (others.sum(0) == 1)
        if not keep.any():
            break
        now[rows[r[keep]]] = points[cols[c[keep]]]
    return now


def _used(now: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Indices of the detections already taken by a marker of ``now``."""
    taken = now[np.isfinite(now[:, 0])]
    if not len(taken):
        return np.zeros(0, np.int64)
    return np.linalg.norm(taken[:, None] - points[None], axis=-1).argmin(1)
