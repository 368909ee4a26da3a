"""A vectorised numpy z-buffer rasterizer for triangle meshes (pinhole camera, CPU).

Triangles are scan-converted all at once: every (triangle, pixel row) pair of the
triangles' bounding boxes gets the exact span of pixel centres inside the triangle (from
the crossings of the row with the edges), and the spans are expanded to pixels with
``np.repeat``, so there is no Python loop over triangles, rows or pixels and no pixel is
tested outside its triangle. The depth test is an exact scatter-min
(``np.minimum.at``) of an int64 key that packs the float32 depth above the triangle index:
the nearest triangle wins every pixel, ties go to the lower triangle index, and the
result does not depend on the order in which triangles are processed.

Conventions (shared/DESIGN.md): OpenCV camera; pixel ``(u, v)`` is column ``u``, row
``v``; integer coordinates are pixel centres. A pixel belongs to a triangle when its
centre lies inside it or on its boundary (both triangles of a shared edge claim it; the
depth test picks one), so a closed mesh has no cracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import InputError, describe
from ...geometry import project_camera_points
from ...types import F64
from ...validation import as_K, as_points, check_range

__all__ = ["Fragments", "rasterize", "face_normals"]

#: Bits of the z-buffer key below the depth: triangle indices must be below 2**24.
_FACE_BITS = 24
#: Barycentric slack: a pixel centre within this of an edge counts as inside, so shared
#: edges never leave a one-pixel crack through rounding.
_EDGE_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class Fragments:
    """The visible surface of a rasterised mesh: one fragment per covered pixel.

    Attributes:
        pixels: (P,) int64 flat pixel indices ``v * width + u``, ascending.
        faces: (P,) int64 index of the winning (nearest) face of each pixel.
        bary: (P, 3) float64 perspective-correct barycentric weights of that face's three
            vertices at the pixel centre (they sum to 1; interpolating camera-frame vertex
            positions with them gives the exact ray/triangle intersection).
        depth: (P,) float64 camera-frame Z of the intersection, in the units of the input.
        height, width: image size in pixels.
    """

    pixels: NDArray[np.int64]
    faces: NDArray[np.int64]
    bary: F64
    depth: F64
    height: int
    width: int

    def __len__(self) -> int:
        return int(self.pixels.shape[0])

    def interpolate(self, vertex_values: ArrayLike, faces: ArrayLike) -> F64:
        """Interpolate per-vertex values at the fragments.

        Args:
            vertex_values: (V, C) float values per vertex.
            faces: (F, 3) int vertex indices, the array that was rasterised.

        Returns:
            (P, C) float64 values at the pixel centres.
        """
        vals = np.asarray(vertex_values, dtype=np.float64)
        tri = np.asarray(faces)[self.faces]  # (P, 3)
        return np.einsum("pk,pkc->pc", self.bary, vals[tri])


def face_normals(points: ArrayLike, faces: ArrayLike) -> F64:
    """Unnormalised face normals ``(b - a) x (c - a)`` (right-hand rule, counter-clockwise a, b, c).

    Args:
        points: (V, 3) float64 vertex positions.
        faces: (F, 3) int vertex indices.

    Returns:
        (F, 3) float64; the length is twice the triangle area.

    Example:
        >>> face_normals([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        array([[0., 0., 1.]])
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces)
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    return np.cross(b - a, c - a)


def rasterize(
    points_cam: ArrayLike,
    faces: ArrayLike,
    K: ArrayLike,
    height: int,
    width: int,
    *,
    near: float = 1e-3,
    cull_backfaces: bool = True,
) -> Fragments:
    """Rasterise a triangle mesh with a z-buffer.

    Args:
        points_cam: (V, 3) float64 vertex positions in the camera frame (any length unit).
        faces: (F, 3) int vertex indices; with ``cull_backfaces`` they must be wound
            counter-clockwise seen from outside (outward normal by the right-hand rule).
        K: (3, 3) intrinsics or a Camera, full-image pixels.
        height: image height in pixels.
        width: image width in pixels.
        near: faces with a vertex at ``Z <= near`` are dropped (no clipping; the scenes
            keep every object well in front of the camera).
        cull_backfaces: drop faces whose outward side faces away from the camera centre.

    Returns:
        The :class:`Fragments`; empty if nothing is visible.

    Raises:
        InputError: for bad shapes, a bad K, a non-positive size or face indices out of range.

    Example:
        >>> K = np.array([[10.0, 0, 1.5], [0, 10.0, 1.5], [0, 0, 1]])
        >>> square = np.array([[-0.5, -0.5, 5], [0.5, -0.5, 5], [0.5, 0.5, 5], [-0.5, 0.5, 5]])
        >>> frag = rasterize(square, [[0, 2, 1], [0, 3, 2]], K, 4, 4)
        >>> frag.pixels.tolist(), frag.depth.tolist()
        ([5, 6, 9, 10], [5.0, 5.0, 5.0, 5.0])
    """
    P = as_points(points_cam, "points_cam", 3)
    F = np.asarray(faces)
    if F.size == 0:
        F = F.reshape(0, 3)
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise InputError(f"faces must be an (F, 3) integer array, got {describe(faces)}")
    if F.size and (F.min() < 0 or F.max() >= len(P)):
        raise InputError(f"faces must index the {len(P)} vertices, got indices in [{F.min()}, {F.max()}]")
    if F.shape[0] >= 1 << _FACE_BITS:
        raise InputError(f"faces must number fewer than {1 << _FACE_BITS}, got {F.shape[0]}")
    k = as_K(K, allow_skew=True)
    check_range("height", height, 1, None, integer=True)
    check_range("width", width, 1, None, integer=True)
    check_range("near", near, 0.0, None, low_open=True)
    H, W = int(height), int(width)
    F = F.astype(np.int64)

    uv, front = project_camera_points(P, k, min_depth=near)  # each vertex once
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    keep = front[F].all(axis=1)
    if cull_backfaces:
        n = np.cross(b - a, c - a)
        keep &= np.einsum("ij,ij->i", n, a) < 0.0
    ids = np.flatnonzero(keep)
    z = P[F[ids], 2]  # (T, 3)
    u, v = uv[F[ids], 0], uv[F[ids], 1]

    x0 = np.maximum(np.ceil(u.min(axis=1)), 0).astype(np.int64)
    x1 = np.minimum(np.floor(u.max(axis=1)), W - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(v.min(axis=1)), 0).astype(np.int64)
    y1 = np.minimum(np.floor(v.max(axis=1)), H - 1).astype(np.int64)
    # Edge-function coefficients relative to the box origin: w_i(du, dv) = A_i du + B_i dv + C_i.
    uo, vo = u - x0[:, None], v - y0[:, None]
    i1, i2 = [1, 2, 0], [2, 0, 1]
    A = vo[:, i1] - vo[:, i2]
    B = uo[:, i2] - uo[:, i1]
    C = uo[:, i1] * vo[:, i2] - uo[:, i2] * vo[:, i1]
    area = C.sum(axis=1)  # twice the signed screen area (edge functions at the origin sum to it)
    ok = (x1 >= x0) & (y1 >= y0) & (np.abs(area) > 1e-12)
    sel = np.flatnonzero(ok)
    ids, x0, y0, y1 = ids[sel], x0[sel], y0[sel], y1[sel]
    u, v, z = u[sel], v[sel], z[sel]
    inv_area = (1.0 / area[sel])[:, None]
    inv_z = 1.0 / z
    # per face: A (3), B (3), C (3) normalised barycentric coefficients, 1/z of the vertices (3)
    coef = np.concatenate([A[sel] * inv_area, B[sel] * inv_area, C[sel] * inv_area, inv_z], axis=1)
    # 1/Z is affine in screen space: kz(du, dv) = Ak du + Bk dv + Ck.
    Ak = (coef[:, 0:3] * inv_z).sum(axis=1)
    Bk = (coef[:, 3:6] * inv_z).sum(axis=1)
    Ck = (coef[:, 6:9] * inv_z).sum(axis=1)

    empty = np.iinfo(np.int64).max
    zbuf = np.full(H * W, empty, dtype=np.int64)
    # scanline spans: one (face, row) pair per pixel row of each face's box
    rows = y1 - y0 + 1
    pt = np.repeat(np.arange(len(ids)), rows)
    py = np.arange(len(pt)) - np.repeat(np.cumsum(rows) - rows, rows) + y0[pt]
    pu, pv = u[pt], v[pt]
    fy = py.astype(np.float64)
    xl = np.full(len(pt), np.inf)
    xr = np.full(len(pt), -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            ua, va, ub, vb = pu[:, i], pv[:, i], pu[:, j], pv[:, j]
            cross = (fy >= np.minimum(va, vb)) & (fy <= np.maximum(va, vb)) & (va != vb)
            xe = ua + (fy - va) * ((ub - ua) / (vb - va))
            xl = np.where(cross, np.minimum(xl, xe), xl)
            xr = np.where(cross, np.maximum(xr, xe), xr)
    xs = np.maximum(np.ceil(xl - _EDGE_EPS), 0.0)
    xe_ = np.minimum(np.floor(xr + _EDGE_EPS), W - 1.0)
    n = np.where(xe_ >= xs, xe_ - xs + 1.0, 0.0).astype(np.int64)
    xs_i = xs.astype(np.int64) if len(xs) else np.zeros(0, np.int64)
    kz0 = Ak[pt] * (xs - x0[pt]) + Bk[pt] * (fy - y0[pt]) + Ck[pt]
    total = int(n.sum())
    if total:
        local = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
        kz = np.repeat(kz0, n) + np.repeat(Ak[pt], n) * local
        face = np.repeat(pt, n)
        pixel = np.repeat(py * W + xs_i, n) + local
        key = ((1.0 / kz).astype(np.float32).view(np.int32).astype(np.int64) << _FACE_BITS) | face
        np.minimum.at(zbuf, pixel, key)

    pix = np.flatnonzero(zbuf != empty)
    t = zbuf[pix] & ((1 << _FACE_BITS) - 1)
    c = coef[t]
    row, col = np.divmod(pix, W)
    du = (col - x0[t]).astype(np.float64)[:, None]
    dv = (row - y0[t]).astype(np.float64)[:, None]
    q = (c[:, 0:3] * du + c[:, 3:6] * dv + c[:, 6:9]) * c[:, 9:12]  # screen barycentrics / z
    s = q.sum(axis=1)
    bary = q / s[:, None]
    return Fragments(pixels=pix, faces=ids[t], bary=bary, depth=1.0 / s, height=H, width=W)
