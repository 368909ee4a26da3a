from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import (
    align_rotation_y,
    apply_intrinsics,
    box_corners,
    cell_centers,
    intrinsics_for_stride,
    orthonormalize,
    project_points,
    rotation_about_y,
    rotation_angle_deg,
    symmetric_rotation_angle_deg,
    transform_points,
    unproject_pixels,
)
from lightproto.testing.poses import random_rotation

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def test_convention_u_is_column():
    # fx 500, cx 320, cy 240: (0.1, 0, 2) lands at column 345, row 240, not (240, 345).
    uv = apply_intrinsics(np.array([[0.1, 0.0, 2.0]]), K)
    np.testing.assert_allclose(uv, [[345.0, 240.0]])
    assert not np.allclose(uv, [[240.0, 345.0]])


def test_apply_intrinsics_behind_camera_is_nan():
    uv = apply_intrinsics(np.array([[0.1, 0.0, -2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), K)
    assert np.isnan(uv[:2]).all()
    np.testing.assert_allclose(uv[2], [320.0, 240.0])


def test_project_unproject_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, size=(50, 3))
    R, t = random_rotation(rng), np.array([0.1, -0.05, 3.0])
    cam = transform_points(pts, R, t)
    uv = project_points(pts, R, t, K)
    back = unproject_pixels(uv, cam[:, 2], K)
    np.testing.assert_allclose(back, cam, atol=1e-12)


def test_cell_centers_match_stride_intrinsics():
    # A point projected with the full K onto a cell centre projects with K' onto the integer cell.
    Ks = intrinsics_for_stride(K, 4)
    centres = cell_centers(3, 5, 4)
    rays = unproject_pixels(centres.reshape(-1, 2), np.ones(15), K)
    cells = apply_intrinsics(rays, Ks)
    jj, ii = np.meshgrid(np.arange(5), np.arange(3))
    np.testing.assert_allclose(cells, np.stack([jj, ii], -1).reshape(-1, 2).astype(float), atol=1e-12)
    # The official cx / s scaling is off by (s - 1) / (2 s) = 0.375 cells.
    wrong = K.copy()
    wrong[:2] /= 4
    off = apply_intrinsics(rays, wrong) - cells
    np.testing.assert_allclose(off, 0.375, atol=1e-12)


def test_box_corners_nocs_order():
    c = box_corners([2.0, 4.0, 6.0])
    np.testing.assert_allclose(c[0], [1, 2, 3])
    np.testing.assert_allclose(c[7], [-1, -2, -3])
    np.testing.assert_allclose(c[3], [-1, 2, -3])
    np.testing.assert_allclose(np.ptp(c, axis=0), [2, 4, 6])


def test_rotation_angles():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = random_rotation(rng)
        a = rng.uniform(0, np.pi)
        assert rotation_angle_deg(R, R @ rotation_about_y(a)) == pytest.approx(np.degrees(a), abs=1e-6)
        assert symmetric_rotation_angle_deg(R, R @ rotation_about_y(a)) == pytest.approx(0.0, abs=1e-5)


def test_align_rotation_y_removes_yaw_keeps_axis():
    rng = np.random.default_rng(2)
    for _ in range(20):
        R = random_rotation(rng)
        A = align_rotation_y(R)
        np.testing.assert_allclose(A[:, 1], R[:, 1], atol=1e-12)
        np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
        assert A[0, 2] == pytest.approx(A[2, 0], abs=1e-12)
        # Idempotent and independent of the initial yaw.
        np.testing.assert_allclose(align_rotation_y(R @ rotation_about_y(rng.uniform(0, 6))), A, atol=1e-9)


def test_orthonormalize_is_rotation():
    rng = np.random.default_rng(3)
    M = random_rotation(rng) + 0.01 * rng.normal(size=(3, 3))
    R = orthonormalize(M)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_transform_points_rejects_bad_shapes():
    with pytest.raises(InputError, match="points"):
        transform_points(np.zeros((4, 2)), np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        transform_points(np.zeros((4, 3)), np.eye(2), np.zeros(3))
