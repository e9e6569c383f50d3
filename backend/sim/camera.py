"""A pinhole camera that turns 3-D points of world objects into colour blobs.

Every object is a small set of 3-D points (a ball: its centre ± radius along the world
axes; a beacon: a vertical cylinder's top and bottom rims; the goal: its box corners; a
robot: its box corners). The camera sits at a position and looks along a yaw (heading +
head pan) and a pitch (neck tilt + head tilt, negative down), without roll. A point in the
camera frame (forward f, left l, up u) projects to

    X = -(l / f) / tan(hfov / 2),    Y = (u / f) / tan(vfov / 2),

so the image spans X, Y ∈ [-1, 1] (left → right, bottom → top). An object's blob is the
bounding box of its projected points, clipped to the image; the blob reports the box centre
and the visible share of the image area (times a fill factor: π/4 for the round ball).

Occlusion: an object's box is reduced by the part covered by the boxes of objects that are
nearer the camera (mean forward distance of their points); when less than ``min_visible`` of
it is left, it is not seen. The projection is vectorised over all objects at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

POINTS_PER_OBJECT = 8
# ufunc reductions skip the Python-level wrappers of ndarray.min/max/mean (µs each).
_min = np.minimum.reduce
_max = np.maximum.reduce
_sum = np.add.reduce


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Optics of a head camera (defaults: the ERS-7's 56.9° × 45.2° field of view)."""

    hfov: float = math.radians(56.9)
    vfov: float = math.radians(45.2)
    near: float = 0.02  # m; points nearer than this (or behind) are clamped onto it
    min_visible: float = 0.25  # least unoccluded share of a blob for it to be seen


def ball_points(x: float, y: float, r: float, out: np.ndarray | None = None) -> np.ndarray:
    """8 points of a ball of radius ``r`` resting on the ground at (x, y)."""
    p = np.empty((POINTS_PER_OBJECT, 3)) if out is None else out
    p[:] = (x, y, r)
    p[0, 0] += r
    p[1, 0] -= r
    p[2, 1] += r
    p[3, 1] -= r
    p[4, 2] += r
    p[5, 2] -= r
    return p


def cylinder_points(x: float, y: float, r: float, h: float) -> np.ndarray:
    """8 points of a vertical cylinder (top and bottom, ± radius along x and y)."""
    off = np.array([(r, 0), (-r, 0), (0, r), (0, -r)], dtype=float)
    bottom = np.column_stack([x + off[:, 0], y + off[:, 1], np.zeros(4)])
    top = bottom.copy()
    top[:, 2] = h
    return np.vstack([bottom, top])


def box_points(x0: float, y0: float, x1: float, y1: float, h: float) -> np.ndarray:
    """8 corners of an axis-aligned box on the ground."""
    return np.array([(x, y, z) for z in (0.0, h) for x in (x0, x1) for y in (y0, y1)], dtype=float)


_BOX_CORNERS = np.array([(sx, sy) for sx in (-1, 1) for sy in (-1, 1)], dtype=float)


def oriented_box_points(
    x: float, y: float, angle: float, length: float, width: float, h: float, out: np.ndarray
) -> np.ndarray:
    """8 corners of a box of ``length`` × ``width`` × ``h`` centred at (x, y), rotated."""
    c, s = math.cos(angle), math.sin(angle)
    lx = _BOX_CORNERS[:, 0] * (0.5 * length)
    ly = _BOX_CORNERS[:, 1] * (0.5 * width)
    out[:4, 0] = x + c * lx - s * ly
    out[:4, 1] = y + s * lx + c * ly
    out[:4, 2] = 0.0
    out[4:, :2] = out[:4, :2]
    out[4:, 2] = h
    return out


class Camera:
    """Projects a fixed list of objects (points refreshed by the caller) into blobs.

    Parameters
    ----------
    points : ndarray, shape (n, 8, 3)
        Object points in world coordinates; the caller overwrites the rows of moving
        objects before each :meth:`blobs` call.
    fill : ndarray, shape (n,)
        Share of an object's bounding box its silhouette fills.
    model : CameraModel
    """

    def __init__(self, points: np.ndarray, fill: np.ndarray, model: CameraModel | None = None):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 3 or pts.shape[1:] != (POINTS_PER_OBJECT, 3):
            raise ValueError("points must have shape (n, 8, 3)")
        self._n = len(pts)
        # Stored coordinate-major (3, n·8) so the projection is one matmul and contiguous
        # per-object reductions; ``points`` is an (n, 8, 3) view of the same memory.
        self._pt = np.ascontiguousarray(pts.reshape(-1, 3).T)
        self.points = self._pt.T.reshape(self._n, POINTS_PER_OBJECT, 3)
        assert np.shares_memory(self.points, self._pt)
        self.fill = np.asarray(fill, dtype=float)
        self._fill = self.fill.tolist()
        self.model = model or CameraModel()
        self._tx = 1.0 / math.tan(self.model.hfov / 2)
        self._ty = 1.0 / math.tan(self.model.vfov / 2)
        # Work buffers of the projection: a tick's perception allocates no arrays. The
        # projection has six rows, forward f, -f, X, Y, -X, -Y (X and Y not yet divided by f),
        # so that one minimum-reduction over each object's points gives -max f (whether any
        # point is in front), min X, min Y, -max X and -max Y. Negating a matrix row negates
        # the dot product exactly (IEEE rounding is symmetric in sign), so these are the
        # values a separate maximum would give, bit for bit.
        n, k = self._n, POINTS_PER_OBJECT
        self._R = np.empty((6, 3))
        self._R18 = self._R.reshape(18)
        self._cam = np.empty((3, 1))
        self._rel = np.empty((3, n * k))
        self._q = np.empty((6, n * k))
        self._f = self._q[0]
        self._f2 = self._f.reshape(n, k)
        self._xy = self._q[2:]
        self._reduce = self._q[1:].reshape(5, n, k)
        # Per object: -max f, min X, min Y, -max X, -max Y (clipped to the image), Σ f.
        self._stats = np.empty((6, n))
        self._box_stats = self._stats[1:5]
        self._move = np.zeros((3, 1))
        self._objects = [self._pt[:, i * k : (i + 1) * k] for i in range(n)]  # 3 × 8 views

    def __reduce__(self) -> tuple[type[Camera], tuple[np.ndarray, np.ndarray, CameraModel]]:
        # Copies and pickles are rebuilt from the points: the work buffers and ``points``
        # are views of one another, which a plain deep copy would cut apart.
        return (Camera, (np.array(self.points), self.fill.copy(), self.model))

    def place(self, i: int, x: float, y: float, template: np.ndarray) -> None:
        """Set object ``i``'s points to ``template`` (3 × 8, coordinate-major, relative to
        a ground point) moved to (x, y)."""
        m = self._move
        m[0, 0] = x
        m[1, 0] = y
        np.add(template, m, out=self._objects[i])

    def _project(
        self, cam: tuple[float, float, float], yaw: float, pitch: float
    ) -> list[list[float]]:
        """Per-object lists ``[-max f, x_min, y_min, -x_max, -y_max, Σ f]``: the forward
        distance f of the object's points (its maximum tells whether one is in front of the
        camera; the sum, over f clamped to ``near``, orders objects by depth) and their image
        box, clipped to the image."""
        cy, sy = math.cos(yaw), math.sin(yaw)
        cp, sp = math.cos(pitch), math.sin(pitch)
        tx, ty = self._tx, self._ty
        # Rows: the camera's forward axis, then its left and up axes pre-scaled so that
        # dividing by the forward distance gives image X and Y directly; each also negated.
        f0, f1, f2 = cp * cy, cp * sy, sp
        x0, x1 = sy * tx, -cy * tx
        y0, y1, y2 = -sp * cy * ty, -sp * sy * ty, cp * ty
        self._R18[:] = (
            f0, f1, f2, -f0, -f1, -f2,
            x0, x1, 0.0, y0, y1, y2,
            -x0, -x1, -0.0, -y0, -y1, -y2,
        )  # fmt: skip
        c = self._cam
        c[0, 0], c[1, 0], c[2, 0] = cam
        np.subtract(self._pt, c, out=self._rel)
        np.matmul(self._R, self._rel, out=self._q)
        f, st = self._f, self._stats
        np.maximum(f, self.model.near, out=f)  # points behind are clamped onto the near plane
        np.divide(self._xy, f, out=self._xy)
        _min(self._reduce, axis=2, out=st[:5])
        np.maximum(self._box_stats, -1.0, out=self._box_stats)
        np.minimum(self._box_stats, 1.0, out=self._box_stats)
        _sum(self._f2, axis=1, out=st[5])
        return st.tolist()

    def _boxes(
        self, cam: tuple[float, float, float], yaw: float, pitch: float
    ) -> tuple[list[float], list[float], list[float], list[float], list[bool], list[float]]:
        """x_min, y_min, x_max, y_max, seen (in front and a box of non-zero area inside the
        image) and Σ f of every object, as plain lists."""
        nf, lx, ly, nhx, nhy, fsum = self._project(cam, yaw, pitch)
        hx = [-v for v in nhx]
        hy = [-v for v in nhy]
        behind = -self.model.near
        seen = [nf[j] < behind and hx[j] > lx[j] and hy[j] > ly[j] for j in range(self._n)]
        return lx, ly, hx, hy, seen, fsum

    def project(
        self, cam: tuple[float, float, float], yaw: float, pitch: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clipped image boxes of every object.

        Returns
        -------
        boxes : ndarray (n, 4)
            x_min, y_min, x_max, y_max, clipped to the image.
        seen : ndarray (n,) bool
            Whether any part of the object is in front of the camera and inside the image.
        depth : ndarray (n,)
            Mean forward distance of the object's points (orders objects for occlusion).
        """
        lx, ly, hx, hy, seen, fsum = self._boxes(cam, yaw, pitch)
        boxes = np.array([lx, ly, hx, hy]).T.copy()
        return boxes, np.array(seen, dtype=bool), np.array(fsum) / POINTS_PER_OBJECT

    def _occlude(
        self,
        lx: list[float],
        ly: list[float],
        hx: list[float],
        hy: list[float],
        seen: list[bool],
        fsum: list[float],
    ) -> list[float]:
        """Blob sizes (0 when unseen); clears ``seen[j]`` of an object less than
        ``min_visible`` of which is left uncovered by nearer objects' boxes."""
        n = self._n
        idx = [j for j in range(n) if seen[j]]
        # Each pair of seen objects once: the overlap of their boxes covers the farther one
        # (comparing sums of the points' depths orders objects as their means do: all have
        # 8 points). A box's cover adds up over the others in index order, as a loop over
        # the nearer objects of each one would.
        covered = [0.0] * n
        for a, i in enumerate(idx):
            for j in idx[a + 1 :]:
                ox = min(hx[i], hx[j]) - max(lx[i], lx[j])
                if ox > 0:
                    oy = min(hy[i], hy[j]) - max(ly[i], ly[j])
                    if oy > 0:
                        if fsum[i] < fsum[j]:
                            covered[j] += ox * oy
                        elif fsum[j] < fsum[i]:
                            covered[i] += ox * oy
        size = [0.0] * n
        min_vis = self.model.min_visible
        fill = self._fill
        for j in idx:
            area = (hx[j] - lx[j]) * (hy[j] - ly[j])
            visible = 1.0 - min(covered[j] / area, 1.0)
            if visible < min_vis:
                seen[j] = False
            else:
                size[j] = 0.25 * area * visible * fill[j]
        return size

    def blob_lists(
        self, cam: tuple[float, float, float], yaw: float, pitch: float
    ) -> tuple[list[float], list[float], list[float], list[bool]]:
        """:meth:`blobs` as plain lists over the objects (what a platform reads every tick:
        a handful of objects, for which Python floats beat small arrays).

        Returns
        -------
        centre_x, centre_y, size, seen
        """
        lx, ly, hx, hy, seen, fsum = self._boxes(cam, yaw, pitch)
        size = self._occlude(lx, ly, hx, hy, seen, fsum)
        cx = [(a + b) * 0.5 for a, b in zip(lx, hx, strict=True)]
        cy = [(a + b) * 0.5 for a, b in zip(ly, hy, strict=True)]
        return cx, cy, size, seen

    def blobs(
        self, cam: tuple[float, float, float], yaw: float, pitch: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Blob centre, size and box of every object after occlusion.

        Returns
        -------
        centre : ndarray (n, 2)
        size : ndarray (n,)
            Visible share of the image area, 0 when unseen.
        boxes : ndarray (n, 4)
        seen : ndarray (n,) bool
        """
        lx, ly, hx, hy, seen, fsum = self._boxes(cam, yaw, pitch)
        size = self._occlude(lx, ly, hx, hy, seen, fsum)
        boxes = np.array([lx, ly, hx, hy]).T.copy()
        centre = 0.5 * (boxes[:, :2] + boxes[:, 2:])
        return centre, np.array(size), boxes, np.array(seen, dtype=bool)
