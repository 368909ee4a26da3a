"""Pure geometry on numpy arrays: rigid transforms, projection, boxes, rotations, symmetry.

No state, no I/O, no torch. Conventions (shared/DESIGN.md): ``X_cam = R @ X_obj + t``;
pixel ``u = fx X / Z + cx`` is the column, ``v = fy Y / Z + cy`` the row; integer pixel
coordinates are pixel centres.

Every projection in lightproto goes through one kernel, :func:`project_camera_points`
(with its derivative :func:`project_camera_points_jacobian` beside it), and so follows
one rule behind the camera: a point with ``Z <= min_depth`` is not valid and projects
to NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._typing import F64
from .errors import InputError
from .validation import as_K, as_points, check_range

__all__ = [
    "transform_points",
    "project_camera_points",
    "project_camera_points_jacobian",
    "apply_intrinsics",
    "project_points",
    "unproject_pixels",
    "cell_centers",
    "intrinsics_for_stride",
    "box_corners",
    "rotation_angle_deg",
    "symmetric_rotation_angle_deg",
    "align_rotation_y",
    "rotation_about_y",
    "orthonormalize",
]


def transform_points(points: ArrayLike, rotation: ArrayLike, translation: ArrayLike) -> F64:
    """Apply a rigid transform ``R @ X + t`` to row points.

    Args:
        points: (N, 3) float64 points in the source frame.
        rotation: (3, 3) float64, source -> target.
        translation: (3,) float64, target frame.

    Returns:
        (N, 3) float64 points in the target frame.

    Example:
        >>> transform_points([[1.0, 0.0, 0.0]], np.eye(3), [0.0, 0.0, 2.0])
        array([[1., 0., 2.]])
    """
    p = as_points(points, "points", 3)
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    if R.shape != (3, 3):
        raise InputError(f"rotation must be (3, 3), got shape {R.shape}")
    return p @ R.T + t


def _as_camera_points(points_cam: ArrayLike) -> F64:
    """``points_cam`` as a float64 array of shape (..., 3); InputError otherwise (non-finite values pass)."""
    try:
        p = np.asarray(points_cam, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"points_cam must be a (..., 3) numeric array, got {type(points_cam).__name__}") from None
    if p.ndim == 0 or p.shape[-1] != 3:
        raise InputError(f"points_cam must be (..., 3) float, got shape {p.shape}")
    return p


def project_camera_points(
    points_cam: ArrayLike, K: ArrayLike, *, min_depth: float = 0.0
) -> tuple[F64, NDArray[np.bool_]]:
    """Pinhole projection of camera-frame points to pixels: lightproto's one projection kernel.

    With ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` a point ``(X, Y, Z)`` goes to
    ``u = fx X / Z + s Y / Z + cx`` (the column) and ``v = fy Y / Z + cy`` (the row). The
    skew ``s`` is modelled (the PnP solvers refuse a nonzero one themselves).

    **Behind the camera.** A point with ``Z <= min_depth`` has no projection: its
    ``valid`` entry is False and its ``uv`` row is NaN, never the mirrored pixel that
    dividing by a negative Z gives nor an inf. NaN propagates through anything that
    forgets the mask (a min, a hull, a distance), where a mirrored pixel would silently
    look plausible. Callers state their own treatment through the mask: the solvers
    count such a point as infinitely wrong (error inf), box bounds use only the valid
    corners, drawing clips segments to a near plane before projecting.

    Non-finite coordinates are not refused: a NaN Z is not valid; a NaN or inf X or Y
    at a valid Z gives a non-finite pixel with ``valid`` True.

    Args:
        points_cam: (..., 3) float64 camera-frame points, any leading shape.
        K: (3, 3) intrinsics or a Camera, full-image pixels.
        min_depth: the nearest depth that projects, exclusive, in the unit of
            ``points_cam``; >= 0 (0 = everything strictly in front of the camera).

    Returns:
        ``(uv, valid)``: (..., 2) float64 pixels (u, v), NaN rows where not valid, and
        (...,) bool ``Z > min_depth``.

    Raises:
        InputError: on a bad shape, K or min_depth.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> uv, valid = project_camera_points([[0.1, -0.2, 2.0], [0.1, -0.2, -2.0]], K)
        >>> uv
        array([[345., 190.],
               [ nan,  nan]])
        >>> valid
        array([ True, False])
    """
    p = _as_camera_points(points_cam)
    k = as_K(K, allow_skew=True)
    check_range("min_depth", min_depth, 0.0, None)
    return _project_camera_points(p, k, float(min_depth))


def _project_camera_points(p: F64, k: F64, min_depth: float = 0.0) -> tuple[F64, NDArray[np.bool_]]:
    """:func:`project_camera_points` on validated arrays, for the solvers' inner loops (no checks)."""
    z = p[..., 2]
    valid = z > min_depth
    z = np.where(valid, z, np.nan)  # dividing by NaN makes the invalid rows NaN, without a warning
    uv = np.empty(p.shape[:-1] + (2,))
    # This order of operations is the one every copy used before; keep it (bit-identical results).
    uv[..., 0] = k[0, 0] * p[..., 0] / z + k[0, 1] * p[..., 1] / z + k[0, 2]
    uv[..., 1] = k[1, 1] * p[..., 1] / z + k[1, 2]
    return uv, valid


def project_camera_points_jacobian(points_cam: ArrayLike, K: ArrayLike, *, min_depth: float = 0.0) -> F64:
    """Derivative of :func:`project_camera_points` with respect to the camera-frame point.

    ``d(u, v) / d(X, Y, Z) = [[fx / Z, s / Z, -(fx X + s Y) / Z^2], [0, fy / Z, -fy Y / Z^2]]``.
    The chain rule gives any other derivative: for a pose parameter ``a``,
    ``d(u, v) / da = J @ d(X, Y, Z) / da``.

    Args:
        points_cam: (..., 3) float64 camera-frame points, any leading shape.
        K: (3, 3) intrinsics or a Camera, full-image pixels.
        min_depth: as in :func:`project_camera_points`: the rows of points with
            ``Z <= min_depth`` are NaN.

    Returns:
        (..., 2, 3) float64 Jacobians, rows (u, v), columns (X, Y, Z). The array is a view
        of a component-major (2, 3, ...) buffer, so each ``J[..., i, j]`` is contiguous
        (what a chain rule over component arrays reads fastest).

    Raises:
        InputError: on a bad shape, K or min_depth.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> project_camera_points_jacobian([[0.1, -0.2, 2.0]], K)[0]
        array([[250. ,   0. , -12.5],
               [  0. , 250. ,  25. ]])
    """
    p = _as_camera_points(points_cam)
    k = as_K(K, allow_skew=True)
    check_range("min_depth", min_depth, 0.0, None)
    return _project_camera_points_jacobian(p, k, float(min_depth))


def _project_camera_points_jacobian(p: F64, k: F64, min_depth: float = 0.0) -> F64:
    """:func:`project_camera_points_jacobian` on validated arrays, for the solvers' inner loops (no checks)."""
    z = p[..., 2]
    inv_z = 1.0 / np.where(z > min_depth, z, np.nan)
    x, y = p[..., 0] * inv_z, p[..., 1] * inv_z
    J = np.empty((2, 3) + p.shape[:-1])
    J[0, 0] = k[0, 0] * inv_z
    J[0, 1] = k[0, 1] * inv_z
    J[0, 2] = -(k[0, 0] * x + k[0, 1] * y) * inv_z
    J[1, 0] = 0.0 * inv_z  # 0, or NaN where not valid
    J[1, 1] = k[1, 1] * inv_z
    J[1, 2] = -k[1, 1] * y * inv_z
    return np.moveaxis(J, (0, 1), (-2, -1))


def apply_intrinsics(points_cam: ArrayLike, K: ArrayLike) -> F64:
    """Divide camera-frame points by their depth and apply ``K``: :func:`project_camera_points` without the mask.

    Points with Z <= 0 are behind the camera and have no projection: they come back
    as NaN rather than as a mirrored pixel.

    Args:
        points_cam: (N, 3) float64, camera frame, finite.
        K: (3, 3) intrinsics or a Camera, full-image pixels.

    Returns:
        (N, 2) float64 pixels (u, v); NaN rows where Z <= 0.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> apply_intrinsics(np.array([[0.1, -0.2, 2.0]]), K)
        array([[345., 190.]])
    """
    return project_camera_points(as_points(points_cam, "points_cam", 3), K)[0]


def project_points(points_obj: ArrayLike, rotation: ArrayLike, translation: ArrayLike, K: ArrayLike) -> F64:
    """Project object-frame points to pixels: ``project_camera_points(transform_points(...))``.

    Args:
        points_obj: (N, 3) float64, object frame.
        rotation: (3, 3) object -> camera.
        translation: (3,) camera frame, same units as ``points_obj``.
        K: (3, 3) intrinsics or a Camera.

    Returns:
        (N, 2) float64 pixels (u, v); NaN rows where behind the camera (Z <= 0).

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> project_points([[0.1, 0.0, 0.0]], np.eye(3), [0.0, 0.0, 2.0], K)
        array([[345., 240.]])
    """
    return project_camera_points(transform_points(points_obj, rotation, translation), K)[0]


def unproject_pixels(pixels: ArrayLike, depth: ArrayLike, K: ArrayLike) -> F64:
    """Back-project pixels at known depth (Z) to camera-frame points.

    Args:
        pixels: (N, 2) float64 pixels (u, v).
        depth: (N,) float64 Z values, in the unit wanted for the output.
        K: (3, 3) intrinsics or a Camera.

    Returns:
        (N, 3) float64 camera-frame points.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> unproject_pixels([[345.0, 190.0]], [2.0], K)
        array([[ 0.1, -0.2,  2. ]])
    """
    uv = as_points(pixels, "pixels", 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    if z.shape[0] != uv.shape[0]:
        raise InputError(f"depth must have {uv.shape[0]} entries, got {z.shape[0]}")
    k = as_K(K, allow_skew=True)
    y = (uv[:, 1] - k[1, 2]) / k[1, 1]
    x = (uv[:, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
    return np.stack([x * z, y * z, z], axis=1)


def cell_centers(height: int, width: int, stride: int) -> F64:
    """Full-image pixel centres of the cells of a feature map of the given stride.

    Cell (i, j) of a stride-``s`` map covers pixels ``s*j .. s*j + s - 1``; its centre
    is ``u = s * j + (s - 1) / 2`` (1.5 for s = 4, shared/SOLVER_NOTES.md 1.4). Using these
    pixels with the full-image K is exact; dividing ``cx`` by ``s`` is not.

    Args:
        height: feature map height in cells.
        width: feature map width in cells.
        stride: image pixels per cell.

    Returns:
        (height, width, 2) float64 pixels (u, v).

    Example:
        >>> cell_centers(1, 2, 4)[0]
        array([[1.5, 1.5],
               [5.5, 1.5]])
    """
    off = (stride - 1) / 2.0
    u = stride * np.arange(width, dtype=np.float64) + off
    v = stride * np.arange(height, dtype=np.float64) + off
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def intrinsics_for_stride(K: ArrayLike, stride: float) -> F64:
    """Intrinsics of a map whose cell (i, j) is centred on :func:`cell_centers`.

    ``fx' = fx / s`` and ``cx' = (cx + 0.5) / s - 0.5``, so projecting with ``K'`` gives
    cell coordinates exactly. The official code uses ``cx / s``, which is off by
    ``(s - 1) / (2 s)`` cells.

    Example:
        >>> intrinsics_for_stride(np.array([[400., 0., 319.5], [0., 400., 239.5], [0., 0., 1.]]), 4)[0]
        array([100. ,   0. ,  79.5])
    """
    k = as_K(K, allow_skew=True).copy()
    k[0, 0] /= stride
    k[0, 1] /= stride
    k[1, 1] /= stride
    k[0, 2] = (k[0, 2] + 0.5) / stride - 0.5
    k[1, 2] = (k[1, 2] + 0.5) / stride - 0.5
    return k


def box_corners(size: ArrayLike) -> F64:
    """The 8 corners of a centred box with the given extents, in NOCS ``get_3d_bbox`` order.

    Args:
        size: (3,) extents along x, y, z.

    Returns:
        (8, 3) float64: (+,+,+), (+,+,-), (-,+,+), (-,+,-), (+,-,+), (+,-,-), (-,-,+), (-,-,-)
        times half the extents.

    Example:
        >>> box_corners([2.0, 2.0, 2.0])[1]
        array([ 1.,  1., -1.])
    """
    s = np.asarray(size, dtype=np.float64).reshape(3) / 2.0
    signs = np.array(
        [[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1], [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]],
        dtype=np.float64,
    )
    return signs * s


def rotation_angle_deg(R1: ArrayLike, R2: ArrayLike) -> float:
    """Geodesic angle between two rotations in degrees, in [0, 180].

    Example:
        >>> round(rotation_angle_deg(np.eye(3), rotation_about_y(np.pi / 2)), 6)
        90.0
    """
    a = np.asarray(R1, dtype=np.float64)
    b = np.asarray(R2, dtype=np.float64)
    c = (np.trace(a @ b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def symmetric_rotation_angle_deg(R1: ArrayLike, R2: ArrayLike) -> float:
    """Angle between the object y axes of two rotations, in degrees.

    For objects symmetric about y (bottle, bowl, can) this is the only observable part
    of the rotation error.

    Example:
        >>> round(symmetric_rotation_angle_deg(np.eye(3), rotation_about_y(1.0)), 6)
        0.0
    """
    a = np.asarray(R1, dtype=np.float64)[:, 1]
    b = np.asarray(R2, dtype=np.float64)[:, 1]
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_about_y(angle_rad: float) -> F64:
    """(3, 3) rotation by ``angle_rad`` about the y axis (right-handed).

    Example:
        >>> np.round(rotation_about_y(np.pi / 2) @ [1.0, 0.0, 0.0], 6) + 0.0
        array([ 0.,  0., -1.])
    """
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def align_rotation_y(R: ArrayLike) -> F64:
    """Canonicalise a rotation of a y-symmetric object by removing its yaw about object y.

    Returns ``R @ S`` where ``S`` is the rotation about y that makes ``R[0, 2] == R[2, 0]``
    (the NOCS / SPD ``align_rotation``; shared/PAPER_NOTES.md C.7). The y axis
    ``R[:, 1]`` is unchanged.

    Example:
        >>> R = rotation_about_y(0.7)
        >>> np.allclose(align_rotation_y(R), np.eye(3))
        True
    """
    r = np.asarray(R, dtype=np.float64)
    theta_x = r[0, 0] + r[2, 2]
    theta_y = r[0, 2] - r[2, 0]
    n = np.hypot(theta_x, theta_y)
    if n == 0:
        return r.copy()
    S = np.array([[theta_x / n, 0.0, -theta_y / n], [0.0, 1.0, 0.0], [theta_y / n, 0.0, theta_x / n]])
    return r @ S


def orthonormalize(R: ArrayLike) -> F64:
    """The rotation nearest to ``R`` in the Frobenius norm (SVD projection, det +1).

    Example:
        >>> np.allclose(orthonormalize(2.0 * np.eye(3)), np.eye(3))
        True
    """
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt
