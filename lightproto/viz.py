"""Pictures of detections: 3D boxes with axes and labels, NOCS maps, inlier overlays, panels.

Everything draws with OpenCV onto a *copy* of an ``H x W x 3`` ``uint8`` RGB image at the
caller's resolution; colours are RGB triples (OpenCV's drawing functions do not care about
channel order, so nothing is converted). Lines are anti-aliased and their thickness scales
with the image (:func:`line_thickness`). Pixel coordinates follow DESIGN.md: ``u`` is the
column and integer coordinates are pixel centres, which is also OpenCV's drawing convention.

The paper-style figure (image | mean-branch NOCS | instance-branch NOCS, as in the
supplementary material of Fischer et al., ICCV 2025) is::

    boxes = draw_detections(image, detections, camera)
    mean = draw_nocs_map(nocs_map_from_correspondences(mean_corr, h, w, stride), size=(w, h))
    inst = draw_nocs_map(nocs_map_from_correspondences(inst_corr, h, w, stride), size=(w, h))
    figure = side_by_side([boxes, mean, inst], ["detections", "mean NOCS", "instance NOCS"])
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError, describe
from .geometry import box_corners, project_camera_points
from .types import F64, Correspondences, Detection
from .validation import as_image, as_K, as_points, as_width_height, check_range

__all__ = [
    "PALETTE",
    "AXIS_COLORS",
    "OUTLIER_COLOR",
    "category_color",
    "line_thickness",
    "draw_detections",
    "draw_nocs_map",
    "nocs_map_from_correspondences",
    "overlay_inliers",
    "side_by_side",
    "draw_reliability_diagram",
]

Color = tuple[int, int, int]

#: Box colour of each 0-based category id (cycled for more categories), RGB. None is pure
#: red, green or blue, which are the axis colours.
PALETTE: tuple[Color, ...] = (
    (255, 127, 14),  # orange: bottle
    (23, 190, 207),  # cyan: bowl
    (148, 103, 189),  # purple: camera
    (255, 221, 51),  # yellow: can
    (227, 119, 194),  # pink: laptop
    (188, 189, 34),  # olive: mug
)
#: Colours of the object x, y, z axes, RGB.
AXIS_COLORS: tuple[Color, Color, Color] = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
#: Colour of points with a negative label in :func:`overlay_inliers`.
OUTLIER_COLOR: Color = (160, 160, 160)

_SHIFT = 4  # fractional bits of the coordinates given to cv2.line
_FONT = cv2.FONT_HERSHEY_SIMPLEX
# The 12 box edges as corner index pairs: corners (geometry.box_corners order) that differ in one sign.
_SIGNS = box_corners([2.0, 2.0, 2.0])
_BOX_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(_SIGNS[i] != _SIGNS[j]) == 1])


def category_color(category_id: int) -> Color:
    """The box colour of a 0-based category id, RGB.

    Example:
        >>> category_color(0), category_color(6)
        ((255, 127, 14), (255, 127, 14))
    """
    check_range("category_id", category_id, 0, None, integer=True)
    return PALETTE[int(category_id) % len(PALETTE)]


def line_thickness(width: int, height: int) -> int:
    """Line thickness in pixels for an image: 2 px at 640 x 480, growing with the shorter side.

    Args:
        width: image width in pixels.
        height: image height in pixels.

    Returns:
        ``max(1, round(min(width, height) / 240))``.

    Example:
        >>> line_thickness(640, 480), line_thickness(4032, 3024), line_thickness(64, 48)
        (2, 13, 1)
    """
    return max(1, round(min(width, height) / 240))


def _font(width: int, height: int) -> tuple[float, int]:
    """(font scale, text thickness) for label text: about 13 px tall at 640 x 480."""
    scale = max(0.35, min(width, height) / 800.0)
    return scale, max(1, round(scale * 1.5))


def _color(value: Any, name: str) -> Color:
    c = np.asarray(value)
    if c.shape != (3,) or not np.issubdtype(c.dtype, np.number) or not np.isfinite(c).all():
        raise InputError(f"{name} must be an RGB triple of numbers in [0, 255], got {describe(value)}")
    if c.min() < 0 or c.max() > 255:
        raise InputError(f"{name} must be an RGB triple in [0, 255], got {c.tolist()}")
    r, g, b = (int(round(float(x))) for x in c)
    return (r, g, b)


# ----------------------------------------------------------------------------- clipping


def _clip_near(a: F64, b: F64, near: float) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Clip 3D segments (M, 3) to the half space Z >= near; returns (a', b', keep)."""
    za, zb = a[:, 2], b[:, 2]
    keep = (za >= near) | (zb >= near)
    a2, b2 = a.copy(), b.copy()
    cut = keep & ((za < near) | (zb < near))
    if cut.any():
        t = (near - za[cut]) / (zb[cut] - za[cut])  # zb != za where exactly one end is in front
        p = a[cut] + t[:, None] * (b[cut] - a[cut])
        p[:, 2] = near
        a_behind = za[cut] < near
        a2[np.flatnonzero(cut)[a_behind]] = p[a_behind]
        b2[np.flatnonzero(cut)[~a_behind]] = p[~a_behind]
    return a2, b2, keep


def _clip_rect(a: F64, b: F64, lo: F64, hi: F64) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Liang-Barsky clipping of 2D segments (M, 2) to the box [lo, hi]; returns (a', b', keep)."""
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    keep = np.ones(len(a), dtype=bool)
    for p, q in ((-d, a - lo), (d, hi - a)):
        for k in range(2):
            pk, qk = p[:, k], q[:, k]
            parallel = pk == 0
            keep &= ~(parallel & (qk < 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(parallel, 0.0, qk / np.where(parallel, 1.0, pk))
            t0 = np.where(~parallel & (pk < 0), np.maximum(t0, t), t0)
            t1 = np.where(~parallel & (pk > 0), np.minimum(t1, t), t1)
    keep &= t0 <= t1
    return a + t0[:, None] * d, a + t1[:, None] * d, keep


def _project_segments(a: F64, b: F64, K: F64, near: float, width: int, height: int, margin: float) -> F64:
    """Project camera-frame segments (M, 3) -> visible 2D segments (M', 2, 2), clipped to the image."""
    a3, b3, keep = _clip_near(a, b, near)
    if not keep.any():
        return np.zeros((0, 2, 2))
    # After the clip every endpoint has Z >= near > 0, so every one projects (valid).
    a2 = project_camera_points(a3[keep], K)[0]
    b2 = project_camera_points(b3[keep], K)[0]
    lo = np.array([-margin, -margin])
    hi = np.array([width - 1 + margin, height - 1 + margin])
    a2, b2, inside = _clip_rect(a2, b2, lo, hi)
    return np.stack([a2[inside], b2[inside]], axis=1)


def _draw_segments(img: NDArray[np.uint8], segs: F64, color: Color, thickness: int) -> None:
    pts = np.round(segs * (1 << _SHIFT)).astype(np.int64)
    for (x0, y0), (x1, y1) in pts.tolist():
        cv2.line(img, (x0, y0), (x1, y1), color, thickness, cv2.LINE_AA, _SHIFT)


# ----------------------------------------------------------------------------- boxes


def _as_detections(detections: Any) -> list[Detection]:
    if isinstance(detections, Detection):
        return [detections]
    if isinstance(detections, (str, bytes, np.ndarray)) or not isinstance(detections, Iterable):
        raise InputError(f"detections must be a list of Detection, got {describe(detections)}")
    out = list(detections)
    for i, d in enumerate(out):
        if not isinstance(d, Detection):
            raise InputError(f"detections[{i}] must be a Detection, got {describe(d)}")
        pose = np.concatenate([np.ravel(d.rotation), np.ravel(d.translation), np.ravel(d.size)])
        if pose.shape != (15,) or not np.isfinite(pose).all():
            raise InputError(f"detections[{i}] must have a finite (3, 3) rotation, (3,) translation and size")
    return out


def _check_camera_size(camera: Any, width: int, height: int) -> None:
    cw, ch = getattr(camera, "width", None), getattr(camera, "height", None)
    if cw is not None and ch is not None and (cw, ch) != (width, height):
        raise InputError(
            f"camera must be for the image's size {width}x{height}, got a camera for {cw}x{ch}; "
            "use camera.resized(width, height)"
        )


def _draw_label(img: NDArray[np.uint8], text: str, anchor: F64, color: Color) -> None:
    """Text on a filled box of ``color`` whose bottom-left is at ``anchor`` (u, v), kept inside the image."""
    h, w = img.shape[:2]
    scale, thick = _font(w, h)
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, thick)
    pad = max(1, thick)
    bw, bh = tw + 2 * pad, th + base + 2 * pad
    x = int(np.clip(round(anchor[0]), 0, max(0, w - bw)))
    y = int(np.clip(round(anchor[1]) - bh, 0, max(0, h - bh)))
    cv2.rectangle(img, (x, y), (x + bw - 1, y + bh - 1), color, cv2.FILLED)
    luminance = 0.299 * color[0] + 0.587 * color[1] + 0.114 * color[2]
    ink = (0, 0, 0) if luminance > 128 else (255, 255, 255)
    cv2.putText(img, text, (x + pad, y + pad + th), _FONT, scale, ink, thick, cv2.LINE_AA)


def draw_detections(
    image: NDArray[np.uint8],
    detections: Sequence[Detection] | Detection,
    camera: Any,
    *,
    thickness: int | None = None,
    axes: bool = True,
    labels: bool = True,
    near: float = 0.01,
) -> NDArray[np.uint8]:
    """Draw each detection's 3D box, object axes and a "category score" label.

    The 12 edges of :meth:`Detection.box_corners` are projected with ``camera`` in the
    category's :data:`PALETTE` colour; the object x, y, z axes start at the box centre,
    are half the box diagonal long and are red, green, blue. Farther detections are drawn
    first; labels come after all boxes, above the top-left of each visible box.

    Note:
        Parts of a box behind the camera are clipped in 3D to the plane ``Z = near``
        before projection, so an edge that crosses the camera plane is drawn out to the
        image border in the direction it leaves, never mirrored through the centre (as
        projecting a point with Z < 0 would do). A box entirely behind ``near`` draws
        nothing; 2D segments are clipped to the image exactly.

    Args:
        image: (H, W, 3) uint8 RGB; not modified.
        detections: Detection objects (a single one is accepted), metric poses.
        camera: Camera or (3, 3) K of this image, full-image pixels. A Camera with a
            width and height must match the image's.
        thickness: line thickness in pixels; default :func:`line_thickness`.
        axes: draw the object axes.
        labels: draw the labels.
        near: clipping plane in metres, > 0.

    Returns:
        (H, W, 3) uint8 RGB, a new array.

    Raises:
        InputError: on a bad image, a non-Detection, a bad camera (or one of another
            size), or a bad thickness or near.
    """
    img = as_image(image, "image", min_size=1).copy()
    dets = _as_detections(detections)
    K = as_K(camera, "camera")
    h, w = img.shape[:2]
    _check_camera_size(camera, w, h)
    if thickness is None:
        thickness = line_thickness(w, h)
    check_range("thickness", thickness, 1, None, integer=True)
    check_range("near", near, 0.0, None, low_open=True)
    t = int(thickness)
    margin = float(2 * t + 2)
    pending_labels: list[tuple[str, F64, Color]] = []
    for det in sorted(dets, key=lambda d: -float(d.translation[2])):
        corners = det.box_corners()
        segs = _project_segments(corners[_BOX_EDGES[:, 0]], corners[_BOX_EDGES[:, 1]], K, near, w, h, margin)
        color = category_color(det.category_id)
        _draw_segments(img, segs, color, t)
        if axes:
            origin = np.asarray(det.translation, dtype=np.float64)
            length = 0.5 * float(np.linalg.norm(det.size))
            ends = origin + length * np.asarray(det.rotation, dtype=np.float64).T  # row k: tip of axis k
            for k in range(3):
                axis = _project_segments(origin[None], ends[k : k + 1], K, near, w, h, margin)
                _draw_segments(img, axis, AXIS_COLORS[k], t)
        if labels and len(segs):
            pts = segs.reshape(-1, 2)
            anchor = np.array([pts[:, 0].min(), pts[:, 1].min() - t])
            pending_labels.append((f"{det.category} {det.score:.2f}", anchor, color))
    for text, anchor, color in pending_labels:  # labels last, so no box covers one
        _draw_label(img, text, anchor, color)
    return img


# ----------------------------------------------------------------------------- NOCS maps


def draw_nocs_map(
    points_obj: ArrayLike,
    *,
    size: tuple[int, int] | None = None,
    image: NDArray[np.uint8] | None = None,
    alpha: float = 1.0,
    background: Any = (0, 0, 0),
) -> NDArray[np.uint8]:
    """Colour a map of normalised object coordinates the NOCS way: RGB = xyz + 0.5.

    Channel ``c`` of a pixel is ``round(clip(points_obj[..., c] + 0.5, 0, 1) * 255)``, so the
    prototype's centre is (128, 128, 128) and its +x corner side is red. A pixel with any
    non-finite coordinate (NaN = no match) gets ``background``, or shows ``image``.

    Args:
        points_obj: (h, w, 3) float, normalised object frame (unit box diagonal, centred),
            NaN where there is no coordinate; e.g. from :func:`nocs_map_from_correspondences`.
        size: (width, height) of the output; the map is resized with nearest neighbours
            (cells stay crisp). Default: the map's own size, or ``image``'s.
        image: (H, W, 3) uint8 RGB to draw over: the map is resized to it and blended with
            weight ``alpha`` where it has coordinates; elsewhere the image shows through.
        alpha: opacity of the map over ``image``, in [0, 1].
        background: RGB colour where there is no coordinate and no ``image``.

    Returns:
        (h', w', 3) uint8 RGB, a new array.

    Raises:
        InputError: if points_obj is not (h, w, 3) numeric, size disagrees with image, or
            alpha or background are out of range.

    Example:
        >>> m = np.full((1, 2, 3), np.nan); m[0, 0] = (0.0, 0.5, -0.5)
        >>> draw_nocs_map(m)[0].tolist()
        [[128, 255, 0], [0, 0, 0]]
    """
    try:
        p = np.asarray(points_obj, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"points_obj must be an (h, w, 3) float array, got {describe(points_obj)}") from None
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] < 1 or p.shape[1] < 1:
        raise InputError(f"points_obj must be an (h, w, 3) float array, got shape {p.shape}")
    check_range("alpha", alpha, 0.0, 1.0)
    bg = _color(background, "background")
    valid: NDArray[Any] = np.asarray(np.isfinite(p).all(axis=2))
    rgb: NDArray[Any] = np.zeros(p.shape, dtype=np.uint8)
    rgb[valid] = np.round(np.clip(p[valid] + 0.5, 0.0, 1.0) * 255.0).astype(np.uint8)
    base = None if image is None else as_image(image, "image", min_size=1)
    if base is not None:
        target = (base.shape[1], base.shape[0])
        if size is not None and tuple(size) != target:
            raise InputError(f"size must be None or the image's (width, height) {target}, got {size}")
        size = target
    if size is not None:
        sw, sh = as_width_height(size, "size")
        if (sw, sh) != (p.shape[1], p.shape[0]):
            rgb = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_NEAREST)
            valid = cv2.resize(valid.astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST).astype(bool)
    if base is None:
        rgb[~valid] = bg
        return rgb
    out = base.copy()
    blend = (1.0 - alpha) * base[valid].astype(np.float64) + alpha * rgb[valid].astype(np.float64)
    out[valid] = np.round(blend).astype(np.uint8)
    return out


def nocs_map_from_correspondences(
    correspondences: Correspondences | Sequence[Correspondences], height: int, width: int, stride: int = 1
) -> F64:
    """Scatter matched prototype points into a map of cells: the input of :func:`draw_nocs_map`.

    Each match lands in the cell of its pixel: cell (i, j) of a stride-``s`` map holds the
    full-image pixels ``u`` in ``[s*j - 0.5, s*j + s - 0.5)`` (centre ``s*j + (s-1)/2``, as
    :func:`lightproto.geometry.cell_centers`), likewise ``v``. Where several matches share a
    cell, the one with the highest score wins (ties: the first given).

    Args:
        correspondences: one Correspondences or several (e.g. one per category);
            ``points2d`` full-image pixels (u, v), ``points3d`` normalised object frame.
        height: image height in pixels.
        width: image width in pixels.
        stride: image pixels per cell (1 = one cell per pixel).

    Returns:
        (ceil(height / stride), ceil(width / stride), 3) float64, NaN where no match.

    Example:
        >>> c = Correspondences([[5.5, 1.5], [6.0, 2.0]], [[0.1, 0.2, 0.3], [0.4, 0.4, 0.4]], [0.5, 0.9], [0, 1], 0)
        >>> nocs_map_from_correspondences(c, 4, 8, stride=4)[0].tolist()
        [[nan, nan, nan], [0.4, 0.4, 0.4]]
    """
    check_range("height", height, 1, None, integer=True)
    check_range("width", width, 1, None, integer=True)
    check_range("stride", stride, 1, None, integer=True)
    items = [correspondences] if isinstance(correspondences, Correspondences) else list(correspondences)
    for i, c in enumerate(items):
        if not isinstance(c, Correspondences):
            raise InputError(f"correspondences[{i}] must be a Correspondences, got {describe(c)}")
    mh, mw = -(-int(height) // int(stride)), -(-int(width) // int(stride))
    out = np.full((mh, mw, 3), np.nan)
    if not items:
        return out
    p2 = np.concatenate([c.points2d for c in items]).reshape(-1, 2)
    p3 = np.concatenate([c.points3d for c in items]).reshape(-1, 3)
    sc = np.concatenate([c.scores for c in items]).reshape(-1)
    col = np.floor((p2[:, 0] + 0.5) / stride).astype(np.int64)
    row = np.floor((p2[:, 1] + 0.5) / stride).astype(np.int64)
    inside = (row >= 0) & (row < mh) & (col >= 0) & (col < mw)
    cell = row[inside] * mw + col[inside]
    order = np.lexsort((np.arange(len(cell)), -sc[inside], cell))  # by cell, best score, then input order
    cell_sorted = cell[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell_sorted[1:] != cell_sorted[:-1]
    winners = order[first]
    out.reshape(-1, 3)[cell[winners]] = p3[inside][winners]
    return out


# ----------------------------------------------------------------------------- points


def _disk_offsets(radius: int) -> NDArray[np.int64]:
    r = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    inside = dx**2 + dy**2 <= radius * radius + radius  # a round disk at small radii
    return np.stack([dy[inside], dx[inside]], axis=1)


def overlay_inliers(
    image: NDArray[np.uint8],
    pixels: ArrayLike,
    colors: Any = None,
    *,
    labels: ArrayLike | None = None,
    radius: int | None = None,
    alpha: float = 1.0,
) -> NDArray[np.uint8]:
    """Draw a filled dot at each pixel, coloured per point, per label or all alike.

    Dots are centred on the nearest pixel centre, ``(floor(u + 0.5), floor(v + 0.5))``;
    parts outside the image are dropped. Where dots overlap, a later point may cover an
    earlier one. Vectorised over the points (one pass per disk offset).

    Args:
        image: (H, W, 3) uint8 RGB; not modified.
        pixels: (N, 2) float, full-image pixels (u, v), e.g. ``Detection.inlier_pixels``.
        colors: one RGB triple for all points, or (N, 3) RGB in [0, 255]; default yellow
            (255, 255, 0). Not together with ``labels``.
        labels: (N,) int; label ``k >= 0`` gets ``PALETTE[k % 6]``, a negative one
            :data:`OUTLIER_COLOR` (e.g. instance ids from a multi-instance solver).
        radius: dot radius in pixels, >= 0 (0 = single pixels); default
            :func:`line_thickness`.
        alpha: opacity in [0, 1].

    Returns:
        (H, W, 3) uint8 RGB, a new array.

    Raises:
        InputError: on a bad image, pixels, colours, labels, radius or alpha.

    Example:
        >>> img = overlay_inliers(np.zeros((4, 4, 3), np.uint8), [[1.2, 2.4]], (9, 8, 7), radius=0)
        >>> img[2, 1].tolist(), int(img.sum())
        ([9, 8, 7], 24)
    """
    img = as_image(image, "image", min_size=1)
    uv = as_points(pixels, "pixels", 2)
    n = len(uv)
    h, w = img.shape[:2]
    if labels is not None and colors is not None:
        raise InputError("colors and labels must not both be given, got both")
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (n,) or not (np.issubdtype(lab.dtype, np.integer) or lab.size == 0):
            raise InputError(f"labels must be ({n},) int, got {describe(lab)}")
        table = np.array(PALETTE + (OUTLIER_COLOR,), dtype=np.float64)
        cols = table[np.where(lab < 0, len(PALETTE), lab.astype(np.int64) % len(PALETTE))]
    elif colors is None:
        cols = np.tile(np.array([255.0, 255.0, 0.0]), (n, 1))
    else:
        c = np.asarray(colors)
        if c.shape == (3,):
            cols = np.tile(np.array(_color(c, "colors"), dtype=np.float64), (n, 1))
        elif c.shape == (n, 3) and np.issubdtype(c.dtype, np.number) and np.isfinite(c).all():
            if n and (c.min() < 0 or c.max() > 255):
                raise InputError(f"colors must be in [0, 255], got values in [{c.min()}, {c.max()}]")
            cols = c.astype(np.float64)
        else:
            raise InputError(f"colors must be an RGB triple or ({n}, 3) RGB, got {describe(colors)}")
    if radius is None:
        radius = line_thickness(w, h)
    check_range("radius", radius, 0, None, integer=True)
    check_range("alpha", alpha, 0.0, 1.0)
    out = img.copy()
    if n == 0:
        return out
    cu = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    cv = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    for dy, dx in _disk_offsets(int(radius)).tolist():
        vv, uu = cv + dy, cu + dx
        m = (vv >= 0) & (vv < h) & (uu >= 0) & (uu < w)
        if not m.any():
            continue
        under = img[vv[m], uu[m]].astype(np.float64)
        out[vv[m], uu[m]] = np.round((1.0 - alpha) * under + alpha * cols[m]).astype(np.uint8)
    return out


# ----------------------------------------------------------------------------- panels


def side_by_side(
    images: Sequence[NDArray[np.uint8]],
    labels: Sequence[str] | None = None,
    *,
    height: int | None = None,
    gap: int | None = None,
) -> NDArray[np.uint8]:
    """Put images in one row at a common height, with an optional caption above each.

    Each image is scaled to ``height`` keeping its aspect ratio (area averaging when it
    shrinks, nearest neighbours when it grows, so low-resolution maps stay crisp). Panels
    are separated by ``gap`` white columns; captions are black on a white band (ASCII
    only: OpenCV's Hershey font).

    Args:
        images: (H_i, W_i, 3) uint8 RGB images, at least one.
        labels: one caption per image, or None.
        height: panel height in pixels; default the tallest image's.
        gap: pixels between panels; default ``max(2, height // 100)``.

    Returns:
        (height [+ caption band], sum of widths + gaps, 3) uint8 RGB.

    Raises:
        InputError: on an empty list, a bad image, a label count that differs, or a bad
            height or gap.

    Example:
        >>> a, b = np.zeros((10, 20, 3), np.uint8), np.zeros((5, 5, 3), np.uint8)
        >>> side_by_side([a, b], gap=2).shape
        (10, 32, 3)
    """
    if isinstance(images, np.ndarray) or not isinstance(images, Sequence) or len(images) == 0:
        raise InputError(f"images must be a non-empty list of HxWx3 uint8 images, got {describe(images)}")
    imgs = [as_image(im, f"images[{i}]", min_size=1) for i, im in enumerate(images)]
    if labels is not None:
        if isinstance(labels, str) or len(labels) != len(imgs):
            raise InputError(f"labels must be one string per image ({len(imgs)}), got {describe(labels)}")
        if not all(isinstance(s, str) for s in labels):
            raise InputError(f"labels must be strings, got {[type(s).__name__ for s in labels]}")
    if height is None:
        height = max(im.shape[0] for im in imgs)
    check_range("height", height, 1, None, integer=True)
    H = int(height)
    if gap is None:
        gap = max(2, H // 100)
    check_range("gap", gap, 0, None, integer=True)
    panels: list[NDArray[Any]] = []
    for im in imgs:
        h, w = im.shape[:2]
        nw = max(1, round(w * H / h))
        if (nw, H) == (w, h):
            panels.append(im)
        else:
            interp = cv2.INTER_AREA if H < h else cv2.INTER_NEAREST
            panels.append(cv2.resize(im, (nw, H), interpolation=interp))
    white = np.full((H, int(gap), 3), 255, dtype=np.uint8)
    row = [panels[0]]
    for p in panels[1:]:
        row += [white, p]
    out = np.concatenate(row, axis=1)
    if labels is None:
        return out
    scale, thick = _font(out.shape[1] // len(panels), H)
    th = cv2.getTextSize("Ag", _FONT, scale, thick)[0][1]
    pad = max(2, th // 2)
    band = np.full((th + 2 * pad + thick, out.shape[1], 3), 255, dtype=np.uint8)
    x = 0
    for p, text in zip(panels, labels, strict=True):
        cv2.putText(band, text, (x + pad, pad + th), _FONT, scale, (0, 0, 0), thick, cv2.LINE_AA)
        x += p.shape[1] + int(gap)
    return np.concatenate([band, out], axis=0)


def draw_reliability_diagram(
    rows: Sequence[dict[str, float]], size: int = 480, title: str = "reliability"
) -> NDArray[np.uint8]:
    """A reliability diagram: observed rate of right detections against predicted probability.

    One bar per bin of :func:`lightproto.calibration.reliability_table` (its height the
    observed rate, its width the bin, a dot at the bin's mean prediction), the diagonal of
    perfect calibration, and the bin counts above the bars. A calibrated score puts the dots
    on the diagonal.

    Args:
        rows: the table's rows (``low``, ``high``, ``count``, ``mean_probability``, ``observed``).
        size: side of the square plot area in pixels.
        title: caption above the plot (ASCII).

    Returns:
        (size + margins, size + margins, 3) uint8 RGB.

    Example:
        >>> draw_reliability_diagram([dict(low=0.0, high=0.5, count=3, mean_probability=0.2, observed=0.33)],
        ...                          size=100).shape
        (160, 150, 3)
    """
    check_range("size", size, 50, 4096, integer=True)
    left, right, top, bottom = 40, 10, 30, 30
    img = np.full((top + size + bottom, left + size + right, 3), 255, dtype=np.uint8)

    def px(p: float, q: float) -> tuple[int, int]:
        return int(round(left + p * size)), int(round(top + (1.0 - q) * size))

    for r in rows:
        missing = {"low", "high", "count", "mean_probability", "observed"} - set(r)
        if missing:
            raise InputError(f"rows must hold low, high, count, mean_probability and observed, got {sorted(r)}")
        x0, y0 = px(r["low"], r["observed"])
        x1, y1 = px(r["high"], 0.0)
        cv2.rectangle(img, (x0 + 1, y0), (x1 - 1, y1), (120, 170, 230), -1)
        cv2.circle(img, px(r["mean_probability"], r["observed"]), max(2, size // 120), (200, 40, 40), -1, cv2.LINE_AA)
        cv2.putText(img, str(int(r["count"])), (x0 + 2, max(top + 10, y0 - 3)), _FONT, 0.3, (60, 60, 60), 1,
                    cv2.LINE_AA)
    cv2.line(img, px(0, 0), px(1, 1), (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, px(0, 1), px(1, 0), (0, 0, 0), 1)
    for v in (0.0, 0.5, 1.0):
        cv2.putText(img, f"{v:.1f}", (px(v, 0)[0] - 8, top + size + 14), _FONT, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"{v:.1f}", (4, px(0, v)[1] + 4), _FONT, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "predicted P(right)", (left + size // 2 - 50, top + size + 26), _FONT, 0.35, (0, 0, 0), 1,
                cv2.LINE_AA)
    cv2.putText(img, title, (left, 18), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img
