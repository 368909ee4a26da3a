"""The pinhole kernel: known answers, the behind-the-camera rule, skew, round trips, its Jacobian."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import (
    apply_intrinsics,
    project_camera_points,
    project_camera_points_jacobian,
    project_points,
    transform_points,
    unproject_pixels,
)
from lightproto.solvers import reprojection_errors
from lightproto.types import Camera

K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
K_SKEW = np.array([[500.0, 3.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])


def _front_points(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-1.0, 1.0, (n, 2)), rng.uniform(0.5, 5.0, n)])


def test_known_answers():
    # by hand: u = 500 X / Z + 320, v = 400 Y / Z + 240
    pts = [[0.2, -0.1, 2.0], [1.0, 1.0, 4.0], [0.0, 0.0, 7.0], [-3.0, 1.5, 0.5]]
    uv, valid = project_camera_points(pts, K)
    np.testing.assert_allclose(uv, [[370.0, 220.0], [445.0, 340.0], [320.0, 240.0], [-2680.0, 1440.0]], rtol=1e-12)
    assert valid.dtype == np.bool_ and valid.all()


def test_u_is_the_column_and_a_camera_is_accepted():
    cam = Camera(fx=500.0, fy=400.0, cx=320.0, cy=240.0, width=640, height=480)
    uv, _ = project_camera_points([[0.0, 0.5, 1.0]], cam)  # straight down: the row grows, the column stays
    np.testing.assert_allclose(uv, [[320.0, 440.0]], rtol=1e-12)


def test_skew_is_modelled():
    # u = 500 X / Z + 3 Y / Z + 320: (0.2, -0.1, 2) -> 370 - 0.15
    uv, valid = project_camera_points([[0.2, -0.1, 2.0]], K_SKEW)
    np.testing.assert_allclose(uv, [[369.85, 220.0]], rtol=1e-12)
    assert valid.all()


@pytest.mark.parametrize("k", [K, K_SKEW], ids=["no-skew", "skew"])
def test_round_trip_with_unproject_pixels(k):
    rng = np.random.default_rng(0)
    pts = _front_points(rng, 200)
    uv, valid = project_camera_points(pts, k)
    assert valid.all()
    np.testing.assert_allclose(unproject_pixels(uv, pts[:, 2], k), pts, rtol=1e-12, atol=1e-12)
    pixels = rng.uniform(0.0, 640.0, (200, 2))
    back, _ = project_camera_points(unproject_pixels(pixels, rng.uniform(0.1, 9.0, 200), k), k)
    np.testing.assert_allclose(back, pixels, rtol=0, atol=1e-9)


def test_behind_the_camera_rule():
    # Z <= min_depth: valid False and a NaN row (never the mirrored pixel), without a warning
    pts = np.array([[0.1, 0.2, -2.0], [0.1, 0.2, 0.0], [0.1, 0.2, -0.0], [0.1, 0.2, 2.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uv, valid = project_camera_points(pts, K)
    np.testing.assert_array_equal(valid, [False, False, False, True])
    assert np.isnan(uv[:3]).all()
    np.testing.assert_allclose(uv[3], [345.0, 280.0], rtol=1e-12)
    mirrored = 500.0 * 0.1 / -2.0 + 320.0
    assert not np.any(uv[0] == mirrored)
    # min_depth is exclusive: Z == min_depth does not project, just above it does
    uv, valid = project_camera_points([[0.0, 0.0, 0.01], [0.0, 0.0, 0.0100001], [0.0, 0.0, 0.005]], K, min_depth=0.01)
    np.testing.assert_array_equal(valid, [False, True, False])
    np.testing.assert_array_equal(np.isnan(uv).all(axis=1), [True, False, True])


def test_non_finite_coordinates():
    uv, valid = project_camera_points([[0.0, 0.0, np.nan], [np.nan, 0.0, 1.0], [np.inf, 0.0, 1.0]], K)
    np.testing.assert_array_equal(valid, [False, True, True])  # a NaN Z is not in front; a NaN X is
    assert np.isnan(uv[0]).all() and np.isnan(uv[1, 0]) and uv[1, 1] == 240.0
    assert uv[2, 0] == np.inf


def test_any_leading_shape():
    rng = np.random.default_rng(1)
    pts = _front_points(rng, 24).reshape(2, 3, 4, 3)
    pts[1, 2, 3, 2] = -1.0
    uv, valid = project_camera_points(pts, K)
    assert uv.shape == (2, 3, 4, 2) and valid.shape == (2, 3, 4)
    flat_uv, flat_valid = project_camera_points(pts.reshape(-1, 3), K)
    # elementwise arithmetic only (no BLAS): the same operations on the same numbers give the same bits
    np.testing.assert_array_equal(uv.reshape(-1, 2), flat_uv)
    np.testing.assert_array_equal(valid.reshape(-1), flat_valid)
    assert valid.sum() == 23
    uv0, valid0 = project_camera_points(np.zeros((0, 3)), K)
    assert uv0.shape == (0, 2) and valid0.shape == (0,)


def test_project_points_and_apply_intrinsics_are_the_kernel():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-1.0, 1.0, (50, 2)), rng.uniform(-2.0, 5.0, 50)])
    uv, _ = project_camera_points(pts, K_SKEW)
    np.testing.assert_array_equal(apply_intrinsics(pts, K_SKEW), uv)  # same function, same operations
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([0.1, 0.0, 1.0])
    expected, _ = project_camera_points(transform_points(pts, R, t), K_SKEW)
    np.testing.assert_array_equal(project_points(pts, R, t, K_SKEW), expected)


def test_solvers_count_points_behind_the_camera_as_infinitely_wrong():
    # the reprojection error of a point at or behind the camera is inf, whatever its pixel
    pts = [[0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, -2.0]]
    err = reprojection_errors([[320.0, 243.0], [320.0, 240.0], [320.0, 240.0]], pts, K, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(err, [3.0, np.inf, np.inf])


@pytest.mark.parametrize("k", [K, K_SKEW], ids=["no-skew", "skew"])
def test_jacobian_matches_central_differences(k):
    rng = np.random.default_rng(3)
    pts = _front_points(rng, 100)
    J = project_camera_points_jacobian(pts, k)
    assert J.shape == (100, 2, 3)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num = (project_camera_points(pts + e, k)[0] - project_camera_points(pts - e, k)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], num, rtol=1e-6, atol=1e-5)


def test_jacobian_known_answer_shapes_and_rule():
    # by hand at (0.2, -0.1, 2): [[fx/Z, s/Z, -(fx X + s Y)/Z^2], [0, fy/Z, -fy Y/Z^2]]
    J = project_camera_points_jacobian([[0.2, -0.1, 2.0], [0.2, -0.1, 0.0]], K_SKEW)
    np.testing.assert_allclose(J[0], [[250.0, 1.5, -(100.0 - 0.3) / 4.0], [0.0, 200.0, 10.0]], rtol=1e-12)
    assert np.isnan(J[1]).all()  # the same rule as the projection: no derivative behind the camera
    pts = _front_points(np.random.default_rng(4), 12).reshape(3, 4, 3)
    Jb = project_camera_points_jacobian(pts, K)
    assert Jb.shape == (3, 4, 2, 3)
    np.testing.assert_array_equal(Jb.reshape(-1, 2, 3), project_camera_points_jacobian(pts.reshape(-1, 3), K))
    assert np.isnan(project_camera_points_jacobian([[0.0, 0.0, 0.5]], K, min_depth=0.5)).all()


@pytest.mark.parametrize("fn", [project_camera_points, project_camera_points_jacobian])
def test_bad_input_is_refused(fn):
    with pytest.raises(InputError, match="points_cam"):
        fn(np.zeros((4, 2)), K)
    with pytest.raises(InputError, match="points_cam"):
        fn(5.0, K)
    with pytest.raises(InputError, match="points_cam"):
        fn([["a", "b", "c"]], K)
    with pytest.raises(InputError, match="K"):
        fn(np.zeros((4, 3)), np.eye(2))
    with pytest.raises(InputError, match="min_depth"):
        fn(np.zeros((4, 3)), K, min_depth=-1.0)
    with pytest.raises(InputError, match="min_depth"):
        fn(np.zeros((4, 3)), K, min_depth=float("nan"))
