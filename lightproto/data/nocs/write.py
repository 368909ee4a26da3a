"""Writing one image and its ground truth in the NOCS layout, every file atomically.

:func:`write_sample` validates everything before it writes anything, removes an old
``_label.pkl`` first and writes the new one last, so that a sample is complete
(:func:`~.layout.is_complete`) exactly when all its files are new; the atomic writes of
:mod:`lightproto._io` make every single file appear whole or not at all.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._io import atomic_path, atomic_write_bytes, atomic_write_text
from ...errors import DataError, InputError, describe
from ...types import CATEGORIES, Camera
from ...validation import as_finite_array, as_image, as_int_array
from ..safe_pickle import dumps_compat
from .layout import (
    BACKGROUND_ID,
    CAMERA_FILE,
    bboxes_from_instance_map,
    label_rotations,
    prefix_path,
    sample_file,
    srt_matrices,
)

__all__ = ["encode_nocs", "write_camera_file", "write_sample"]

#: Tolerance on NOCS coordinates outside [-0.5, 0.5] (one 8-bit quantum).
_NOCS_TOL = 1.0 / 255.0


# ------------------------------------------------------------------ pixel conversions


def encode_nocs(nocs: ArrayLike) -> NDArray[np.uint8]:
    """Object coordinates -> the stored ``_coord.png`` pixels, in cv2's BGR order.

    Args:
        nocs: (H, W, 3) float object coordinates in [-0.5, 0.5] (centred, unit diagonal);
            pixels with any NaN are background and are stored as 0.

    Returns:
        (H, W, 3) uint8 BGR, ready for ``cv2.imwrite``: ``round(255 * (nocs + 0.5))`` with
        the z channel flipped (``1 - z``), as the NOCS files store it.

    Raises:
        InputError: if ``nocs`` is not (H, W, 3), holds inf or leaves [-0.5, 0.5] by more
            than one 8-bit step.

    Example:
        >>> encode_nocs(np.array([[[0.5, 0.0, -0.5]]]))  # x=1 -> 255, y=.5 -> 128, z=0 flipped -> 255
        array([[[255, 128, 255]]], dtype=uint8)
    """
    a = np.asarray(nocs, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"nocs must be (H, W, 3) float object coordinates, got {describe(nocs)}")
    bg = np.asarray(np.isnan(a).any(axis=2))
    v = np.where(bg[..., None], 0.0, a)
    if not np.isfinite(v).all():
        raise InputError("nocs must be finite or NaN (background), got inf")
    if v.size and np.abs(v).max() > 0.5 + _NOCS_TOL:
        raise InputError(
            f"nocs must lie in [-0.5, 0.5] (centred, unit diagonal), got max |value| {np.abs(v).max():.4g}"
        )
    v = np.clip(v + 0.5, 0.0, 1.0)
    v[..., 2] = 1.0 - v[..., 2]
    q = np.rint(v * 255.0).astype(np.uint8)
    q[bg] = 0
    return np.ascontiguousarray(q[..., ::-1])


def _depth_mm(depth: Any, shape: tuple[int, int]) -> NDArray[np.uint16]:
    """Depth as float metres (non-finite or <= 0 = none) or uint16 mm -> (H, W) uint16 mm."""
    a = np.asarray(depth)
    if a.shape != shape:
        raise InputError(f"depth must be {shape} (H, W) like the image, got {describe(depth)}")
    if a.dtype == np.uint16:
        return a
    if not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"depth must be float metres or uint16 millimetres, got {describe(depth)}")
    m = np.where(np.isfinite(a) & (a > 0), a, 0.0)
    if m.max(initial=0.0) * 1000.0 > 65535:
        raise InputError(f"depth must be below 65.535 m to fit uint16 millimetres, got max {m.max():.4g} m")
    return np.rint(m * 1000.0).astype(np.uint16)


# ------------------------------------------------------------------------ argument checks


def _names(x: Any, name: str, n: int) -> list[str]:
    if isinstance(x, str) or not isinstance(x, (Sequence, np.ndarray)):
        raise InputError(f"{name} must be a list of {n} str, got {describe(x)}")
    names = list(x)
    if len(names) != n:
        raise InputError(f"{name} must have {n} entries (one per instance), got {len(names)}")
    for v in names:
        if not isinstance(v, str) or not v or any(c.isspace() for c in v):
            raise InputError(f"{name} entries must be non-empty str without whitespace (a _meta.txt token), got {v!r}")
    return names


def _handle_visible(x: ArrayLike | None, n: int) -> NDArray[np.bool_]:
    if x is None:
        return np.ones(n, dtype=bool)
    raw = np.asarray(x)
    if raw.shape != (n,) or not np.isin(raw, (0, 1)).all():
        raise InputError(f"handle_visible must be (N,) = ({n},) bool, got {describe(x)}")
    return raw.astype(bool)


# ------------------------------------------------------------------------ files


def _imwrite(path: Path, img: NDArray[Any]) -> None:
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise DataError(f"{path}: cv2.imwrite failed")


def write_camera_file(folder: str | os.PathLike[str], camera: Camera) -> None:
    """Write ``folder/camera.json`` (atomically) so that :class:`~lightproto.data.NOCSDataset` uses this camera."""
    atomic_write_text(Path(folder) / CAMERA_FILE, json.dumps(camera.to_dict(), indent=2) + "\n")


def write_sample(
    prefix: str | os.PathLike[str],
    *,
    image: ArrayLike,
    instance_map: ArrayLike,
    category_ids: ArrayLike,
    instance_ids: ArrayLike,
    model_names: Sequence[str],
    rotations: ArrayLike,
    translations: ArrayLike,
    scales: ArrayLike,
    sizes: ArrayLike,
    handle_visible: ArrayLike | None = None,
    nocs: ArrayLike | None = None,
    depth: ArrayLike | None = None,
    distractor_ids: ArrayLike = (),
    distractor_models: Sequence[str] = (),
) -> None:
    """Write one image and its ground truth in the NOCS layout read by :class:`~lightproto.data.NOCSDataset`.

    Writes ``prefix + "_color.png"``, ``"_mask.png"``, ``"_coord.png"`` (if ``nocs``),
    ``"_depth.png"`` (if ``depth``), ``"_meta.txt"`` and, last, ``"_label.pkl"``. Every
    file is written atomically; an existing ``_label.pkl`` is removed first, so the
    sample is complete (:func:`~.layout.is_complete`) exactly when all its files are new.

    Args:
        prefix: the image prefix, e.g. ``OUT/train/00000/0003``; folders are created.
        image: (H, W, 3) uint8 RGB.
        instance_map: (H, W) uint8: 255 background, else the instance id of the pixel
            (targets and distractors).
        category_ids: (N,) int, 0-based (written 1-based).
        instance_ids: (N,) int in [0, 254], distinct: the targets' values in ``instance_map``.
        model_names: N model names (no whitespace).
        rotations: (N, 3, 3) float, object -> camera, rotation matrices.
        translations: (N, 3) float, metres.
        scales: (N,) float > 0, metres: the NOCS -> metric scale (box diagonal).
        sizes: (N, 3) float > 0, normalised box extents.
        handle_visible: (N,) bool, or None for all True.
        nocs: (H, W, 3) float object coordinates (centred, unit diagonal: NOCS - 0.5),
            NaN on background; or None to write no ``_coord.png``.
        depth: (H, W) float metres (non-finite or <= 0 = no depth) or uint16 millimetres;
            or None to write no ``_depth.png``. Stored as REAL-style uint16 millimetres.
        distractor_ids: ids in ``instance_map`` that are not targets; ``_meta.txt`` lists
            them with class 0.
        distractor_models: their model names, or empty for ``"distractor"``.

    Raises:
        InputError: naming the argument, for bad shapes, dtypes or values, overlapping
            ids, or ids in ``instance_map`` that are neither targets nor distractors.
        DataError: if a file cannot be written.

    Note:
        ``_label.pkl`` follows the paper's preprocessing: ``class_ids`` and
        ``instance_ids`` are lists of int, ``model_list`` a list of str, ``bboxes`` int32
        (y1, x1, y2, x2) computed from ``instance_map`` (all zero for an instance without
        pixels), and ``scales``, ``size``, ``rotations``, ``translations``, ``poses``
        ([s R | t]) float32 arrays, ``handle_visibility`` int32 0/1. float32 keeps about
        7 digits. The pickle uses numpy 1 names so the field's tools can load it.
    """
    base = prefix_path(prefix)
    img = as_image(image, "image", min_size=1)
    H, W = img.shape[:2]
    imap = np.asarray(instance_map)
    if imap.shape != (H, W) or imap.dtype != np.uint8:
        raise InputError(f"instance_map must be ({H}, {W}) uint8 like the image, got {describe(instance_map)}")
    cat = as_int_array(category_ids, "category_ids", 0, len(CATEGORIES) - 1)
    n = len(cat)
    inst = as_int_array(instance_ids, "instance_ids", 0, BACKGROUND_ID - 1, n=n)
    names = _names(model_names, "model_names", n)
    R = label_rotations(rotations, n)
    t = as_finite_array(translations, "translations", (n, 3))
    s = as_finite_array(scales, "scales", (n,), positive=True)
    sz = as_finite_array(sizes, "sizes", (n, 3), positive=True)
    hv = _handle_visible(handle_visible, n)
    d_ids = as_int_array(distractor_ids, "distractor_ids", 0, BACKGROUND_ID - 1)
    d_names = ["distractor"] * len(d_ids) if len(distractor_models) == 0 else None
    if d_names is None:
        d_names = _names(distractor_models, "distractor_models", len(d_ids))
    all_ids = np.concatenate([inst, d_ids])
    if len(np.unique(all_ids)) != len(all_ids):
        raise InputError(f"instance_ids and distractor_ids must be distinct, got {inst.tolist()} and {d_ids.tolist()}")
    present = np.unique(imap)
    stray = np.setdiff1d(present[present != BACKGROUND_ID], all_ids)
    if stray.size:
        raise InputError(
            f"instance_map contains ids {stray.tolist()} that are neither in instance_ids {inst.tolist()} "
            f"nor in distractor_ids {d_ids.tolist()}"
        )
    coord = encode_nocs(nocs) if nocs is not None else None
    if coord is not None and coord.shape[:2] != (H, W):
        raise InputError(f"nocs must be ({H}, {W}, 3) like the image, got {describe(nocs)}")
    depth_mm = _depth_mm(depth, (H, W)) if depth is not None else None

    label = {
        "class_ids": [int(c) + 1 for c in cat],
        "instance_ids": [int(i) for i in inst],
        "model_list": names,
        "bboxes": bboxes_from_instance_map(imap, inst).astype(np.int32),
        "scales": s.astype(np.float32),
        "size": sz.astype(np.float32),
        "rotations": R.astype(np.float32),
        "translations": t.astype(np.float32),
        "poses": srt_matrices(s, R, t).astype(np.float32),
        "handle_visibility": hv.astype(np.int32),
    }
    meta_rows = sorted(
        [(int(i), int(c) + 1, m) for i, c, m in zip(inst, cat, names, strict=True)]
        + [(int(i), 0, m) for i, m in zip(d_ids, d_names, strict=True)]
    )
    meta = "".join(f"{i} {c} {m}\n" for i, c, m in meta_rows)

    # The label is the completeness marker (layout.is_complete): removed first, written last,
    # so an interrupted write is never complete.
    label_path = sample_file(base, "label")
    try:
        label_path.unlink(missing_ok=True)
        _imwrite(sample_file(base, "color"), np.ascontiguousarray(img[..., ::-1]))
        _imwrite(sample_file(base, "mask"), np.ascontiguousarray(imap))
        if coord is not None:
            _imwrite(sample_file(base, "coord"), coord)
        if depth_mm is not None:
            _imwrite(sample_file(base, "depth"), np.ascontiguousarray(depth_mm))
        atomic_write_text(sample_file(base, "meta"), meta)
        atomic_write_bytes(label_path, dumps_compat(label))
    except OSError as e:
        raise DataError(f"{e.filename or base}: cannot write sample {str(base)!r} ({e.strerror or e})") from None
