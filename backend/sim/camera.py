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
        # Stored coordinate-major (3, n·8) so the projection is one 3×3 matmul and contiguous
        # per-object reductions; ``points`` is an (n, 8, 3) view of the same memory.
        self._pt = np.ascontiguousarray(pts.reshape(-1, 3).T)
        self.points = self._pt.T.reshape(self._n, POINTS_PER_OBJECT, 3)
        assert np.shares_memory(self.points, self._pt)
        self.fill = np.asarray(fill, dtype=float)
        self.model = model or CameraModel()
        self._tx = 1.0 / math.tan(self.model.hfov / 2)
        self._ty = 1.0 / math.tan(self.model.vfov / 2)
        n = len(self.points)
        self._nearer = np.zeros((n, n), dtype=bool)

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
        cy, sy = math.cos(yaw), math.sin(yaw)
        cp, sp = math.cos(pitch), math.sin(pitch)
        tx, ty = self._tx, self._ty
        n, k = self._n, POINTS_PER_OBJECT
        # Rows: the camera's forward axis, then its left and up axes pre-scaled so that
        # dividing by the forward distance gives image X and Y directly.
        R = np.array(
            [
                [cp * cy, cp * sy, sp],
                [sy * tx, -cy * tx, 0.0],
                [-sp * cy * ty, -sp * sy * ty, cp * ty],
            ]
        )
        q = R @ (self._pt - np.array(cam)[:, None])  # (3, n·8)
        f = q[0]
        near = self.model.near
        front = (f > near).reshape(n, k).any(axis=1)
        np.maximum(f, near, out=f)
        xy = (q[1:] / f).reshape(2, n, k)
        lo = _min(xy, axis=2)
        hi = _max(xy, axis=2)
        np.maximum(lo, -1.0, out=lo)
        np.minimum(lo, 1.0, out=lo)
        np.maximum(hi, -1.0, out=hi)
        np.minimum(hi, 1.0, out=hi)
        seen = front & (hi[0] > lo[0]) & (hi[1] > lo[1])
        boxes = np.empty((n, 4))
        boxes[:, :2] = lo.T
        boxes[:, 2:] = hi.T
        return boxes, seen, _sum(f.reshape(n, k), axis=1) / k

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
        boxes, seen, depth = self.project(cam, yaw, pitch)
        n = len(boxes)
        size = np.zeros(n)
        idx = np.flatnonzero(seen).tolist()
        if idx:
            # Few objects are in view at once: the pairwise occlusion test is cheaper in
            # plain Python over the seen ones than as n × n array operations.
            b = boxes.tolist()
            dep = depth.tolist()
            min_vis = self.model.min_visible
            fill = self.fill
            for j in idx:
                x0, y0, x1, y1 = b[j]
                area = (x1 - x0) * (y1 - y0)
                covered = 0.0
                for i in idx:
                    if dep[i] < dep[j]:
                        u0, v0, u1, v1 = b[i]
                        ox = min(x1, u1) - max(x0, u0)
                        oy = min(y1, v1) - max(y0, v0)
                        if ox > 0 and oy > 0:
                            covered += ox * oy
                visible = 1.0 - min(covered / area, 1.0)
                if visible < min_vis:
                    seen[j] = False
                else:
                    size[j] = 0.25 * area * visible * fill[j]
        centre = (boxes[:, :2] + boxes[:, 2:]) * 0.5
        return centre, size, boxes, seen
