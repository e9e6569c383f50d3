import math

import numpy as np
import pytest

from backend.sim.camera import (
    Camera,
    CameraModel,
    ball_points,
    box_points,
    cylinder_points,
    oriented_box_points,
)

MODEL = CameraModel()
TX = math.tan(MODEL.hfov / 2)
TY = math.tan(MODEL.vfov / 2)


def point_object(x, y, z):
    return np.tile([x, y, z], (8, 1)).astype(float)


def square(x, y, z, half):
    """A small square facing the camera on the x axis: 8 points (corners twice)."""
    pts = [(x, y + sy * half, z + sz * half) for sy in (-1, 1) for sz in (-1, 1)]
    return np.array(pts + pts, dtype=float)


def test_projection_matches_the_pinhole_formula():
    obj = square(2.0, 0.5, 0.3, 1e-4)
    cam = Camera(obj[None], np.ones(1))
    centre, size, _, seen = cam.blobs((0.0, 0.0, 0.1), 0.0, 0.0)
    assert seen[0] and size[0] > 0
    assert centre[0, 0] == pytest.approx(-(0.5 / 2.0) / TX)  # left of the axis → negative X
    assert centre[0, 1] == pytest.approx((0.2 / 2.0) / TY)
    assert cam.project((0.0, 0.0, 0.1), 0.0, 0.0)[2][0] == pytest.approx(2.0)
    # Yawing the camera toward the point centres it; pitching up moves it down the image.
    centre, _, _, _ = cam.blobs((0.0, 0.0, 0.1), math.atan2(0.5, 2.0), 0.0)
    assert centre[0, 0] == pytest.approx(0.0, abs=1e-6)
    centre2, _, _, _ = cam.blobs((0.0, 0.0, 0.1), 0.0, 0.05)
    assert centre2[0, 1] < (0.2 / 2.0) / TY


def test_behind_and_outside_the_field_of_view_is_unseen():
    h = 0.01
    objs = np.stack(
        [
            square(-2.0, 0.0, 0.0, h),  # behind
            square(1.0, 1.2 * TX, 0.0, h),  # beyond the left edge
            square(1.0, 0.0, 1.2 * TY, h),  # above the top edge
            square(1.0, -0.9 * TX, 0.0, h),  # just inside the right edge
        ]
    )
    cam = Camera(objs, np.ones(4))
    centre, size, _, seen = cam.blobs((0.0, 0.0, 0.0), 0.0, 0.0)
    assert seen.tolist() == [False, False, False, True]
    assert size[:3].tolist() == [0.0, 0.0, 0.0] and size[3] > 0
    assert centre[3, 0] == pytest.approx(0.9, abs=0.02)


def test_partly_visible_object_is_clipped_to_the_image():
    sq = square(1.0, TX, 0.0, 0.1)[None]  # centred on the left edge
    cam = Camera(sq, np.ones(1))
    centre, size, boxes, seen = cam.blobs((0.0, 0.0, 0.0), 0.0, 0.0)
    assert seen[0] and boxes[0, 0] == -1.0 and centre[0, 0] > -1.0
    full_area = (0.2 / TX) * (0.2 / TY) / 4
    assert size[0] == pytest.approx(full_area / 2, rel=1e-6)


def test_nearer_objects_occlude_farther_ones():
    # A large square close by hides a small one farther away on the same line of sight.
    near = square(1.0, 0.0, 0.0, 0.2)
    far = square(3.0, 0.0, 0.0, 0.2)
    cam = Camera(np.stack([far, near]), np.ones(2))
    _, size, _, seen = cam.blobs((0.0, 0.0, 0.0), 0.0, 0.0)
    assert seen.tolist() == [False, True]
    # Shifted sideways so that half of the far square is covered: half its size remains.
    far_half = square(3.0, 0.0, 0.0, 0.2)
    near_edge = square(1.0, -0.2 / 3.0, 0.0, 0.2 / 3.0)  # covers y < 0 of far in the image
    cam = Camera(np.stack([far_half, near_edge]), np.ones(2))
    _, size_occ, _, seen = cam.blobs((0.0, 0.0, 0.0), 0.0, 0.0)
    alone = Camera(far_half[None], np.ones(1)).blobs((0.0, 0.0, 0.0), 0.0, 0.0)[1][0]
    assert seen.all() and size_occ[0] == pytest.approx(alone / 2, rel=1e-6)
    assert size_occ[1] == pytest.approx(size[1] / 9, rel=1e-6)  # the near one is whole
    # Order does not matter, only distance.
    cam = Camera(np.stack([near_edge, far_half]), np.ones(2))
    _, size_swapped, _, _ = cam.blobs((0.0, 0.0, 0.0), 0.0, 0.0)
    np.testing.assert_allclose(size_swapped[::-1], size_occ)


def test_looking_down_sees_the_floor_near_the_feet():
    ball = ball_points(0.15, 0.0, 0.04)[None]
    cam = Camera(ball, np.array([math.pi / 4]))
    seen_level = cam.blobs((0.0, 0.0, 0.25), 0.0, 0.0)[3][0]
    seen_down = cam.blobs((0.0, 0.0, 0.25), 0.0, math.radians(-55))[3][0]
    assert not seen_level and seen_down


def test_point_helpers_shapes():
    assert cylinder_points(1, 2, 0.1, 0.5).shape == (8, 3)
    assert box_points(0, 0, 1, 1, 0.3).shape == (8, 3)
    out = np.empty((8, 3))
    oriented_box_points(1.0, 2.0, math.pi / 2, 0.3, 0.18, 0.25, out)
    assert out[:, 0].max() == pytest.approx(1.09) and out[:, 1].max() == pytest.approx(2.15)
    with pytest.raises(ValueError):
        Camera(np.zeros((2, 4, 3)), np.ones(2))
    # Writing through the points view updates the projection.
    cam = Camera(point_object(2.0, 0.0, 0.0)[None], np.ones(1))
    cam.points[0] = point_object(2.0, 0.5, 0.0)
    assert cam.project((0.0, 0.0, 0.0), 0.0, 0.0)[0][0, 0] == pytest.approx(-0.25 / TX)


def test_copies_of_a_camera_keep_their_points_and_buffers_linked():
    import copy
    import pickle

    cam = Camera(np.stack([square(2.0, 0.0, 0.0, 0.1), square(3.0, 0.4, 0.1, 0.2)]), np.ones(2))
    for twin in (copy.deepcopy(cam), pickle.loads(pickle.dumps(cam))):
        # Moving an object through ``points`` must move it in what the copy projects.
        for c in (twin, cam):
            c.points[0] = square(2.0, 0.3, 0.0, 0.1)
        got, want = twin.blobs((0.0, 0.0, 0.0), 0.1, 0.0), cam.blobs((0.0, 0.0, 0.0), 0.1, 0.0)
        assert want[3].all()
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        cam.points[0] = square(2.0, 0.0, 0.0, 0.1)
