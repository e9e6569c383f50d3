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

Occlusion: an object's box is reduced by the part covered by the boxes of objects whose
centres are nearer the camera; when less than ``min_visible`` of it is left, it is not seen.
Everything is vectorised over all objects at once (one call ≈ tens of µs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

POINTS_PER_OBJECT = 8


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
        self.points = np.array(points, dtype=float)
        if self.points.ndim != 3 or self.points.shape[1:] != (POINTS_PER_OBJECT, 3):
            raise ValueError("points must have shape (n, 8, 3)")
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
            Distance from the camera to the object's centroid.
        """
        cy, sy = math.cos(yaw), math.sin(yaw)
        cp, sp = math.cos(pitch), math.sin(pitch)
        # Rows: forward, left, up axes of the camera in world coordinates.
        R = np.array([[cp * cy, cp * sy, sp], [-sy, cy, 0.0], [-sp * cy, -sp * sy, cp]])
        d = self.points - np.asarray(cam)
        q = d @ R.T  # (n, 8, 3)
        f = q[..., 0]
        in_front = f > self.model.near
        any_front = in_front.any(axis=1)
        f = np.maximum(f, self.model.near)
        X = -q[..., 1] / f * self._tx
        Y = q[..., 2] / f * self._ty
        boxes = np.stack([X.min(axis=1), Y.min(axis=1), X.max(axis=1), Y.max(axis=1)], axis=1)
        np.clip(boxes, -1.0, 1.0, out=boxes)
        seen = any_front & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        depth = np.sqrt((d.mean(axis=1) ** 2).sum(axis=1))
        return boxes, seen, depth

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
        w = boxes[:, 2] - boxes[:, 0]
        h = boxes[:, 3] - boxes[:, 1]
        area = np.where(seen, w * h, 0.0)
        # Pairwise overlaps of boxes; row i occludes column j when i is nearer.
        ox = np.minimum(boxes[:, None, 2], boxes[None, :, 2]) - np.maximum(
            boxes[:, None, 0], boxes[None, :, 0]
        )
        oy = np.minimum(boxes[:, None, 3], boxes[None, :, 3]) - np.maximum(
            boxes[:, None, 1], boxes[None, :, 1]
        )
        overlap = np.maximum(ox, 0.0) * np.maximum(oy, 0.0)
        nearer = (depth[:, None] < depth[None, :]) & seen[:, None]
        covered = (overlap * nearer).sum(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            visible = np.where(
                area > 0, 1.0 - np.minimum(covered / np.where(area > 0, area, 1.0), 1.0), 0.0
            )
        seen = seen & (visible >= self.model.min_visible)
        size = np.where(seen, 0.25 * area * visible * self.fill, 0.0)
        centre = np.column_stack(
            [(boxes[:, 0] + boxes[:, 2]) * 0.5, (boxes[:, 1] + boxes[:, 3]) * 0.5]
        )
        return centre, size, boxes, seen
