"""Analytic rasterizer of cuboid prototypes: per-pixel and per-vertex training annotations.

It replaces the official code's PyTorch3D renderer (shared/PAPER_NOTES.md C.1). A
prototype is a box, so each pixel's ray is intersected with each box exactly (slab
method, vectorised over all candidate pixels of all objects); the mesh triangle hit
follows from the A.1 grid layout (the grid cell of the hit point and which half of it),
without testing triangles.

Conventions:

- Placement: ``X_cam = R @ (scale * deformation * v) + t`` with ``v`` the unit-diagonal
  prototype vertex (normalised units), ``t`` and ``scale`` in one unit (metres with the
  metric scale, or normalised units with scale 1). Depth comes out in that unit.
- Map pixel (i, j) of a stride-``s`` map is the ray through the full-image pixel
  ``(s*j + (s-1)/2, s*i + (s-1)/2)`` of the full-image ``K``
  (:func:`lightproto.geometry.cell_centers`). Vertex locations are given both in
  full-image pixels ``(u, v)`` and in map coordinates ``x = (u - (s-1)/2) / s`` (same for y),
  the coordinates at which a (h, w) feature map is sampled bilinearly (align_corners=True).
- Occlusion ``"paper"`` (C.1, ``mask_duplicate``): a pixel covered by more than one object
  is dropped for all of them, without depth ordering. ``"zbuffer"``: the nearest hit wins
  (ties: the lower object index). Either way a vertex is visible iff one of its triangles
  owns at least one pixel after occlusion and it projects inside the map,
  ``0 <= x <= w-1`` and ``0 <= y <= h-1`` (C.1).
- Objects partly behind the camera are cut exactly by the ray/box intersection (only
  hits with depth > 0 count); their vertices with Z <= 0 have NaN locations and are not
  visible. An object whose box strictly contains the camera centre is not rasterised at
  all (empty silhouette, no visible vertex): there is no outside view of the box to
  annotate (a rasterizer without back-face culling, like the official one, would show
  the box's inner faces instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError, describe
from .geometry import box_corners, project_camera_points
from .prototypes import PrototypeBank
from .types import F64
from .validation import as_finite_array, as_int_array, as_K, as_rotations, check_choice, check_range

__all__ = ["OCCLUSION_RULES", "Rasterization", "rasterize"]

#: The accepted values of ``rasterize(..., occlusion=...)``.
OCCLUSION_RULES: tuple[str, ...] = ("paper", "zbuffer")

# Grid id base for the hit axis k = 0, 1, 2 (x, y, z); + 1 on the max side (prototypes.py grid order).
_GRID_BASE = np.array([4, 2, 0], dtype=np.int64)
_CORNER_SIGNS = box_corners([2.0, 2.0, 2.0])  # (8, 3) of +-1


@dataclass(frozen=True, eq=False)
class Rasterization:
    """The annotation of one image: what each map pixel sees and where each vertex lands.

    M objects, a (h, w) map, Vmax the bank's padded vertex count. Per-pixel fields hold
    the state *after* occlusion handling; ``silhouettes`` and ``foreground`` before it.

    Attributes:
        object_index: (h, w) int64, the object owning the pixel, -1 for none or dropped.
        category_id: (h, w) int64, its 0-based category, -1 for none.
        vertex_index: (h, w) int64, the prototype vertex nearest to the hit point on the
            hit face's grid, -1 for none.
        face_index: (h, w) int64, the prototype triangle hit, -1 for none.
        points_obj: (h, w, 3) float64, hit point in the unit-diagonal prototype frame (before
            scale and deformation: a correspondence's 3D point), NaN for none.
        depth: (h, w) float64, camera Z of the hit, in the unit of the translations; inf for none.
        silhouettes: (M, h, w) bool, each object's own coverage, before occlusion.
        foreground: (h, w) bool, union of the silhouettes (the GT mask of C.1).
        vertex_pixels: (M, Vmax, 2) float64 full-image pixels (u, v); NaN where Z <= 0 and
            in padded slots.
        vertex_cells: (M, Vmax, 2) float64 map coordinates (x, y) = (pixels - (s-1)/2) / s; NaN likewise.
        vertex_visible: (M, Vmax) bool; padded slots False.
        stride: the map's stride s.
        occlusion: the rule used, "paper" or "zbuffer".
    """

    object_index: NDArray[np.int64]
    category_id: NDArray[np.int64]
    vertex_index: NDArray[np.int64]
    face_index: NDArray[np.int64]
    points_obj: F64
    depth: F64
    silhouettes: NDArray[np.bool_]
    foreground: NDArray[np.bool_]
    vertex_pixels: F64
    vertex_cells: F64
    vertex_visible: NDArray[np.bool_]
    stride: int
    occlusion: str

    @property
    def num_objects(self) -> int:
        """M."""
        return int(self.silhouettes.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w) of the map."""
        return (int(self.object_index.shape[0]), int(self.object_index.shape[1]))

    @property
    def overlap(self) -> NDArray[np.bool_]:
        """(h, w) bool, pixels covered by more than one object (dropped by the paper rule)."""
        return np.count_nonzero(self.silhouettes, axis=0) > 1


def _candidate_rects(corners_cam: F64, K: F64, stride: int, height: int, width: int) -> NDArray[np.int64]:
    """Map rows y0..y1 and columns x0..x1 whose rays may hit each box, from its camera-frame corners.

    Args:
        corners_cam: (M, 8, 3) box corners in the camera frame.
        K: (3, 3) full-image intrinsics.
        stride: the map stride.
        height: map rows.
        width: map columns.

    Returns:
        (M, 4) int64 (y0, y1, x0, x1), inclusive: the bounding rectangle of the projected
        corners when all are in front of the camera (the projection of a convex body is the
        hull of its corners' projections), the whole map when some are behind; empty
        (y0 > y1) when all are behind or the rectangle misses the map.
    """
    pixels, front = project_camera_points(corners_cam, K)
    with np.errstate(invalid="ignore"):
        cells = (pixels - (stride - 1) / 2.0) / stride
        lo = np.floor(cells.min(axis=1))  # (M, 2) x, y; NaN where a corner is behind
        hi = np.ceil(cells.max(axis=1))
    rect = np.stack(
        [
            np.clip(lo[:, 1], -1, height),
            np.clip(hi[:, 1], -1, height),
            np.clip(lo[:, 0], -1, width),
            np.clip(hi[:, 0], -1, width),
        ],
        axis=1,
    )
    some_behind = ~front.all(axis=1)
    rect[some_behind] = [0, height - 1, 0, width - 1]
    rect = np.nan_to_num(rect, nan=0.0).astype(np.int64)
    rect[:, 0] = np.maximum(rect[:, 0], 0)
    rect[:, 1] = np.minimum(rect[:, 1], height - 1)
    rect[:, 2] = np.maximum(rect[:, 2], 0)
    rect[:, 3] = np.minimum(rect[:, 3], width - 1)
    empty = ~front.any(axis=1) | (rect[:, 2] > rect[:, 3])
    rect[empty, :2] = [1, 0]
    return rect


def rasterize(
    bank: PrototypeBank,
    category_ids: ArrayLike,
    rotations: ArrayLike,
    translations: ArrayLike,
    K: ArrayLike,
    height: int,
    width: int,
    stride: int = 1,
    scales: ArrayLike | None = None,
    deformations: ArrayLike | None = None,
    occlusion: str = "paper",
) -> Rasterization:
    """Rasterize M posed prototypes into a (height, width) map of the given stride.

    Each map pixel's ray (module docstring) is intersected with every object's box
    exactly; the per-pixel fields come from the nearest hit of the owning object and
    each vertex is projected with the full-image ``K``.

    Args:
        bank: the prototypes (and their vertex layout).
        category_ids: (M,) int, 0-based category of each object.
        rotations: (M, 3, 3) float64, object -> camera.
        translations: (M, 3) float64, camera frame, unit of ``scales``.
        K: (3, 3) full-image intrinsics or a Camera.
        height: the map height in cells (for a stride-s map of an H x W image, typically H // s).
        width: the map width in cells (typically W // s).
        stride: full-image pixels per map cell, >= 1.
        scales: (M,) float > 0, each object's scale (box diagonal); None = 1 (normalised units).
        deformations: (M, 3) float > 0, per-axis factors on the unit-diagonal prototype
            (instance mesh, PAPER_NOTES A.4); None = 1. Multiplied with ``scales``.
        occlusion: "paper" (drop pixels covered by several objects) or "zbuffer" (nearest wins).

    Returns:
        A :class:`Rasterization`.

    Raises:
        InputError: on a bad argument (named in the message).

    Example:
        >>> bank = PrototypeBank.from_sizes({"cube": [1.0, 1.0, 1.0]}, feature_dim=4, n_vertices=100)
        >>> K = np.array([[20.0, 0.0, 3.5], [0.0, 20.0, 3.5], [0.0, 0.0, 1.0]])
        >>> r = rasterize(bank, [0], [np.eye(3)], [[0.0, 0.0, 3.0]], K, 8, 8)
        >>> r.object_index[3]  # row 3 crosses the cube (side 1/sqrt(3) at depth ~3)
        array([-1, -1,  0,  0,  0,  0, -1, -1])
        >>> round(float(r.depth[3, 3]), 4), r.points_obj[3, 3].round(4)  # the -z face is seen
        (2.7113, array([-0.0678, -0.0678, -0.2887]))
    """
    if not isinstance(bank, PrototypeBank):
        raise InputError(f"bank must be a PrototypeBank, got {describe(bank)}")
    cats = as_int_array(category_ids, "category_ids", 0, bank.num_categories - 1)
    m = int(cats.shape[0])
    R = as_rotations(rotations, "rotations", m)
    t = as_finite_array(translations, "translations", (m, 3))
    k = as_K(K, allow_skew=True)
    check_range("height", height, 1, None, integer=True)
    check_range("width", width, 1, None, integer=True)
    check_range("stride", stride, 1, None, integer=True)
    h, w, s = int(height), int(width), int(stride)
    s_obj = np.ones(m) if scales is None else as_finite_array(scales, "scales", (m,), positive=True)
    d_obj = np.ones((m, 3))
    if deformations is not None:
        d_obj = as_finite_array(deformations, "deformations", (m, 3), positive=True)
    sd = s_obj[:, None] * d_obj
    check_choice("occlusion", occlusion, OCCLUSION_RULES)
    return _rasterize(bank, cats, R, t, sd, k, h, w, s, occlusion)


def _rasterize(
    bank: PrototypeBank,
    cats: NDArray[np.int64],
    R: F64,
    t: F64,
    sd: F64,
    K: F64,
    h: int,
    w: int,
    s: int,
    occlusion: str,
) -> Rasterization:
    """The work of :func:`rasterize` on validated inputs."""
    m, hw, vmax = cats.shape[0], h * w, bank.max_vertices
    half = bank.extents[cats] / 2.0  # (M, 3) prototype half-extents, normalised units
    cam_obj = -np.einsum("mji,mj->mi", R, t) / sd  # camera centre in each prototype frame
    ray_to_obj = R / sd[:, None, :]  # ray r (camera, Z = 1) -> prototype direction r @ ray_to_obj[m]

    # Per-vertex projections.
    verts_cam = np.matmul(bank.vertices_padded[cats] * sd[:, None, :], np.swapaxes(R, 1, 2)) + t[:, None, :]
    vertex_pixels = project_camera_points(verts_cam, K)[0]  # NaN behind the camera
    vertex_pixels[~bank.valid[cats]] = np.nan
    vertex_cells = (vertex_pixels - (s - 1) / 2.0) / s

    # Rays of the cell centres, r = (x, y, 1) with x = xu[j] - skew * yv[i], y = yv[i] (separable).
    off = (s - 1) / 2.0
    yv = (s * np.arange(h) + off - K[1, 2]) / K[1, 1]
    xu = (s * np.arange(w) + off - K[0, 2]) / K[0, 0]
    skew = K[0, 1] / K[0, 0]

    # Candidate (object, pixel) pairs: each object's projected bounding rectangle.
    inside = (np.abs(cam_obj) < half).all(axis=1)
    corners = np.matmul(_CORNER_SIGNS[None] * (half * sd)[:, None, :], np.swapaxes(R, 1, 2)) + t[:, None, :]
    rects = _candidate_rects(corners, K, s, h, w).tolist()
    obj_l, pix_l, dir_l = [], [], []
    for i in range(m):
        y0, y1, x0, x1 = rects[i]
        if inside[i] or y0 > y1:
            continue
        A = ray_to_obj[i]
        cx, cy = xu[x0 : x1 + 1], yv[y0 : y1 + 1]
        d = (
            A[0][:, None, None] * cx[None, None, :]
            + (A[1] - skew * A[0])[:, None, None] * cy[None, :, None]
            + A[2][:, None, None]
        )
        dir_l.append(d.reshape(3, -1))
        pix_l.append((np.arange(y0, y1 + 1)[:, None] * w + np.arange(x0, x1 + 1)[None, :]).reshape(-1))
        obj_l.append(np.full(pix_l[-1].shape[0], i, dtype=np.int64))
    depth_stack = np.full((m, hw), np.inf)
    if obj_l:
        obj, pix, direction = np.concatenate(obj_l), np.concatenate(pix_l), np.concatenate(dir_l, axis=1)
        obj, pix, tnear, axis, side, point = _intersect(obj, pix, direction, cam_obj, half)
        depth_stack[obj, pix] = tnear
    else:
        obj = pix = axis = np.zeros(0, dtype=np.int64)
        side = np.zeros(0, dtype=bool)
        tnear = np.zeros(0)
        point = np.zeros((3, 0))
    silhouettes = depth_stack < np.inf
    coverage = np.bincount(pix, minlength=hw)  # objects hitting each pixel

    # Occlusion: which (object, pixel) hits own their pixel.
    if occlusion == "paper":
        win = coverage[pix] == 1
    else:
        win = _nearest_wins(obj, pix, tnear, depth_stack.min(axis=0) if m else np.zeros(hw), hw)
    obj, pix, tnear, axis, side, point = obj[win], pix[win], tnear[win], axis[win], side[win], point[:, win]
    cat = cats[obj]
    face, vertex = _face_and_vertex(bank, cat, axis, side, point)

    object_index = np.full(hw, -1, dtype=np.int64)
    object_index[pix] = obj
    category_id = np.full(hw, -1, dtype=np.int64)
    category_id[pix] = cat
    vertex_index = np.full(hw, -1, dtype=np.int64)
    vertex_index[pix] = vertex
    face_index = np.full(hw, -1, dtype=np.int64)
    face_index[pix] = face
    points_obj = np.full((hw, 3), np.nan)
    points_obj[pix] = point.T
    depth = np.full(hw, np.inf)
    depth[pix] = tnear

    # Vertex visibility: a triangle owning a pixel makes its three vertices visible.
    visible = np.zeros((m, vmax), dtype=bool)
    visible[obj[:, None], bank.faces_padded[cat, face]] = True
    with np.errstate(invalid="ignore"):
        x, y = vertex_cells[..., 0], vertex_cells[..., 1]
        visible &= (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)

    return Rasterization(
        object_index=object_index.reshape(h, w),
        category_id=category_id.reshape(h, w),
        vertex_index=vertex_index.reshape(h, w),
        face_index=face_index.reshape(h, w),
        points_obj=points_obj.reshape(h, w, 3),
        depth=depth.reshape(h, w),
        silhouettes=silhouettes.reshape(m, h, w),
        foreground=(coverage > 0).reshape(h, w),
        vertex_pixels=vertex_pixels,
        vertex_cells=vertex_cells,
        vertex_visible=visible,
        stride=s,
        occlusion=occlusion,
    )


def _nearest_wins(
    obj: NDArray[np.int64], pix: NDArray[np.int64], depth: F64, min_depth: F64, hw: int
) -> NDArray[np.bool_]:
    """Z-buffer ownership of hits given in object order: nearest wins, exact ties the lower object."""
    win = depth == min_depth[pix]
    n_win = np.bincount(pix[win], minlength=hw)
    if (n_win > 1).any():
        tied = np.flatnonzero(win & (n_win[pix] > 1))
        _, first = np.unique(pix[tied], return_index=True)  # stable: first occurrence = lowest object
        win[tied] = False
        win[tied[first]] = True
    return win


def _intersect(
    obj: NDArray[np.int64], pix: NDArray[np.int64], direction: F64, cam_obj: F64, half: F64
) -> tuple[NDArray[np.int64], NDArray[np.int64], F64, NDArray[np.int64], NDArray[np.bool_], F64]:
    """Slab-method ray/box intersection in the prototype frames, for P candidate rays.

    Args:
        obj: (P,) int64, the object of each ray.
        pix: (P,) int64, its flat map index.
        direction: (3, P) ray directions in the object's prototype frame (one unit of the
            ray parameter = one unit of camera Z).
        cam_obj: (M, 3) ray origins (camera centres) in the prototype frames.
        half: (M, 3) box half-extents.

    Returns:
        The hits only: obj, pix, depth (ray parameter = camera Z), the box axis whose
        plane is entered (0..2), whether on its max side, and the entry point (3, P') with
        its coordinate on that axis set exactly to +-half.
    """
    o = np.take(cam_obj.T, obj, axis=1)
    hh = np.take(half.T, obj, axis=1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / direction
        t1 = (-hh - o) * inv
        t2 = (hh - o) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tnear = np.maximum(np.maximum(tmin[0], tmin[1]), tmin[2])
    tfar = np.minimum(np.minimum(tmax[0], tmax[1]), tmax[2])
    with np.errstate(invalid="ignore"):
        sel = np.flatnonzero((tnear <= tfar) & (tnear > 0))
    obj, pix, tnear, tmin = obj[sel], pix[sel], tnear[sel], tmin[:, sel]
    direction, o, hh = direction[:, sel], o[:, sel], hh[:, sel]
    axis = np.where(tmin[0] == tnear, 0, np.where(tmin[1] == tnear, 1, 2))
    point = o + tnear * direction
    cols = np.arange(axis.shape[0])
    side = direction[axis, cols] < 0  # entering through the max plane
    h_axis = hh[axis, cols]
    point[axis, cols] = np.where(side, h_axis, -h_axis)
    return obj, pix, tnear, axis, side, point


def _face_and_vertex(
    bank: PrototypeBank, cat: NDArray[np.int64], axis: NDArray[np.int64], side: NDArray[np.bool_], point: F64
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The prototype triangle containing each hit point and the grid vertex nearest to it.

    The grid g follows from the hit axis and side; the cell (m, n) from the in-plane
    coordinates (fast axis: y on x-grids, else x; slow axis: y on z-grids, else z); the
    triangle is the first of the cell iff the fractional parts satisfy ``fa + fb <= 1``
    (A.1 layout: the diagonal runs from (m, n+1) to (m+1, n)).
    """
    if cat.shape[0] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    grid = _GRID_BASE[axis] + side
    fast = np.where(axis == 0, 1, 0)
    slow = np.where(axis == 2, 1, 2)
    kf, ks = cat * 3 + fast, cat * 3 + slow
    counts, origin, step = bank.grid_shapes.reshape(-1), bank.axis_origin.reshape(-1), bank.axis_step.reshape(-1)
    length, n_rows = counts[kf], counts[ks]
    a = (np.where(axis == 0, point[1], point[0]) - origin[kf]) / step[kf]
    b = (np.where(axis == 2, point[1], point[2]) - origin[ks]) / step[ks]
    n = np.clip(np.floor(a).astype(np.int64), 0, length - 2)
    mm = np.clip(np.floor(b).astype(np.int64), 0, n_rows - 2)
    fa, fb = a - n, b - mm
    kg = cat * 7 + grid
    face = bank.grid_face_offsets.reshape(-1)[kg] + 2 * (mm * (length - 1) + n) + (fa + fb > 1.0)
    vertex = bank.grid_vertex_offsets.reshape(-1)[kg] + (mm + (fb > 0.5)) * length + n + (fa > 0.5)
    return face, vertex
