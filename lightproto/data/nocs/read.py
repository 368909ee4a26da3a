"""Reading the files of one NOCS-layout image, each checked and decoded on its own.

Each reader takes the file's path (see :mod:`.layout` for the names) and raises
:class:`~lightproto.errors.DataError` naming the file when it is missing, unreadable,
of the wrong size or malformed. ``_label.pkl`` loads through the restricted unpickler of
:mod:`lightproto.data.safe_pickle` and is validated as the writer validates its inputs.
:func:`lightproto.data.nocs.read_sample` puts the pieces together into a sample.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import DataError, InputError, describe
from ...types import CATEGORIES, F64, Camera
from ...validation import as_finite_array
from ..safe_pickle import safe_load_pickle
from .layout import (
    BACKGROUND_ID,
    CAMERA_FILE,
    LABEL_REQUIRED,
    label_rotations,
    read_file_bytes,
)

__all__ = [
    "decode_nocs",
    "decode_depth",
    "read_camera_file",
    "read_color",
    "read_instance_map",
    "read_depth",
    "read_nocs",
    "read_meta",
    "read_label",
]

#: Composite CAMERA depth value that means "no depth" (object-deformnet's load_depth).
_CAMERA_NO_DEPTH = 32001


# ------------------------------------------------------------------ pixel conversions


def decode_nocs(coord_bgr: NDArray[np.uint8]) -> F64:
    """Stored ``_coord.png`` pixels (cv2 BGR) -> object coordinates (NOCS - 0.5).

    Example:
        >>> decode_nocs(np.array([[[255, 128, 255]]], np.uint8)).round(3)
        array([[[ 0.5  ,  0.002, -0.5  ]]])
    """
    rgb = np.asarray(coord_bgr)[..., ::-1].astype(np.float64) / 255.0
    rgb[..., 2] = 1.0 - rgb[..., 2]
    return rgb - 0.5


def decode_depth(raw: NDArray[Any]) -> F64:
    """A ``_depth.png`` as cv2 reads it (IMREAD_UNCHANGED) -> depth in metres (0 = none).

    A 2D image is uint16 millimetres (REAL). A 3-channel image is the CAMERA composite:
    millimetres = ``ch1 * 256 + ch2`` in cv2 BGR indexing, and 32001 means no depth.

    Example:
        >>> decode_depth(np.array([[1500, 0]], np.uint16))
        array([[1.5, 0. ]])
        >>> decode_depth(np.array([[[0, 5, 220], [0, 125, 1]]], np.uint8))  # 5*256+220, 32001
        array([[1.5, 0. ]])
    """
    a = np.asarray(raw)
    if a.ndim == 3:
        mm = a[..., 1].astype(np.int64) * 256 + a[..., 2].astype(np.int64)
        mm[mm == _CAMERA_NO_DEPTH] = 0
    else:
        mm = a.astype(np.int64)
    return mm.astype(np.float64) / 1000.0


# ------------------------------------------------------------------------ camera file


def read_camera_file(root: str | os.PathLike[str], split: str | None = None) -> Camera | None:
    """The camera of ``root/split/camera.json`` or ``root/camera.json``, or None when neither exists.

    Raises:
        DataError: for a malformed file (named in the message).
    """
    folders = ([Path(root) / split] if split else []) + [Path(root)]
    for folder in folders:
        path = folder / CAMERA_FILE
        if path.is_file():
            try:
                d = json.loads(path.read_text(encoding="utf-8"))
                return Camera(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                              d.get("width"), d.get("height"))
            except (ValueError, KeyError, TypeError, InputError) as exc:
                raise DataError(f"{path}: malformed camera file: {exc}") from None
    return None


# ------------------------------------------------------------------------ images


def _imread(path: Path, unchanged: bool) -> NDArray[Any]:
    """Decode a dataset image, refusing one whose header declares more than MAX_IMAGE_PIXELS pixels.

    Args:
        path: the PNG.
        unchanged: decode as stored (cv2.IMREAD_UNCHANGED: any channels, 16 bit kept);
            False decodes to 8-bit BGR (cv2.IMREAD_COLOR).
    """
    import cv2  # on the first read: importing lightproto.data loads no OpenCV

    from ...imageio import check_pixel_limit, decode_quietly

    if not path.is_file():
        raise DataError(f"{path}: file not found")
    data = read_file_bytes(path)
    try:
        check_pixel_limit(data, str(path))
    except InputError as e:
        raise DataError(f"{path}: {e}") from None
    img = decode_quietly(data, cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: cannot decode the image (corrupt or not a PNG)")
    return img


def read_color(path: Path) -> NDArray[np.uint8]:
    """``_color.png`` -> (H, W, 3) uint8 RGB."""
    img = _imread(path, unchanged=False)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit colour image, got {describe(img)}")
    return np.ascontiguousarray(img[..., ::-1])


def read_instance_map(path: Path, shape: tuple[int, int]) -> NDArray[np.uint8]:
    """``_mask.png`` -> the (H, W) uint8 instance map (255 = background) of an image of ``shape`` (H, W)."""
    m = _imread(path, unchanged=True)
    if m.ndim == 3:
        if m.shape[2] < 3:
            raise DataError(f"{path}: expected a 1- or 3-channel instance map, got {describe(m)}")
        m = m[..., 2]
    if m.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit instance map (255 = background), got {describe(m)}")
    if m.shape != shape:
        raise DataError(f"{path}: instance map is {m.shape[1]}x{m.shape[0]}, the colour image {shape[1]}x{shape[0]}")
    return np.ascontiguousarray(m)


def read_depth(path: Path, shape: tuple[int, int]) -> F64:
    """``_depth.png`` (REAL uint16 mm or the CAMERA composite) -> (H, W) float64 metres, 0 = no depth."""
    raw = _imread(path, unchanged=True)
    if raw.shape[:2] != shape or (raw.ndim == 2 and raw.dtype != np.uint16) or (raw.ndim == 3 and raw.shape[2] < 3):
        raise DataError(f"{path}: expected {shape} uint16 mm or a 3-channel CAMERA composite, got {describe(raw)}")
    return decode_depth(raw)


def read_nocs(path: Path, instance_map: NDArray[np.uint8]) -> F64:
    """``_coord.png`` -> (H, W, 3) float64 object coordinates, NaN where ``instance_map`` is background."""
    shape = instance_map.shape
    raw = _imread(path, unchanged=False)
    if raw.shape[:2] != shape or raw.dtype != np.uint8:
        raise DataError(f"{path}: expected a ({shape[0]}, {shape[1]}, 3) 8-bit NOCS map, got {describe(raw)}")
    nocs = decode_nocs(raw)
    nocs[instance_map == BACKGROUND_ID] = np.nan
    return nocs


# ------------------------------------------------------------------------ meta and label


def read_meta(path: Path) -> dict[int, int]:
    """``_meta.txt`` -> {instance id: 1-based class id (0 = distractor)}."""
    text = read_file_bytes(path).decode("utf-8", errors="replace")
    out: dict[int, int] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        try:
            if len(tok) < 3:
                raise ValueError
            inst, cls = int(tok[0]), int(tok[1])
        except ValueError:
            raise DataError(
                f"{path}: line {lineno} must be 'inst_id cls_id model' or 'inst_id cls_id synset model_id', "
                f"got {line!r}"
            ) from None
        out[inst] = cls
    return out


def _label_array(label: dict[str, Any], key: str, shape: tuple[int, ...], path: Path) -> F64:
    """``label[key]`` as a finite float64 array of ``shape``; a DataError naming the file and key otherwise."""
    try:
        a = np.asarray(label[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int such as 10**400
        raise DataError(f"{path}: key '{key}' must be numeric, got {describe(label[key])}") from None
    if a.size == int(np.prod(shape)) and a.shape != shape:
        a = a.reshape(shape)  # e.g. scales stored as (N, 1), or an empty list
    if a.shape != shape:
        raise DataError(f"{path}: key '{key}' must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise DataError(f"{path}: key '{key}' holds NaN or inf")
    return a


def _model_names(v: Any, n: int, path: Path) -> tuple[str, ...]:
    if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple, np.ndarray)) or len(v) != n:
        raise DataError(f"{path}: key 'model_list' must be a list of {n} names, got {describe(v)}")
    bad = [describe(x) for x in v if not isinstance(x, (str, bytes))]
    if bad:
        raise DataError(f"{path}: key 'model_list' must hold names (str), got {bad[0]}")
    return tuple(x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x) for x in v)


def _as_written(check: Callable[..., F64], path: Path, *args: Any, **kwargs: Any) -> F64:
    """Run one of the writer's checks on read data; its InputError becomes a DataError naming the file."""
    try:
        return check(*args, **kwargs)
    except InputError as e:
        raise DataError(f"{path}: {e}") from None


def _integer_ids(label: dict[str, Any], key: str, n: int, path: Path, low: int, high: int, what: str) -> F64:
    """``label[key]`` as (n,) float64 holding integers in [low, high]; a DataError saying ``what`` otherwise."""
    a = _label_array(label, key, (n,), path)
    if n and (a.min() < low or a.max() > high or not np.all(a == np.round(a))):
        raise DataError(f"{path}: key '{key}' must be {what}, got {a.tolist()}")
    return a


def read_label(path: Path) -> dict[str, Any]:
    """``_label.pkl`` -> the annotations, validated, with 0-based ``category_ids``.

    Returns:
        A dict with ``category_ids`` and ``instance_ids`` (N,) int64, ``model_names`` (N
        str), ``rotations`` (N, 3, 3), ``translations`` (N, 3), ``scales`` (N,), ``sizes``
        (N, 3) float64, ``handle_visible`` (N,) bool (all True when the file has none) and
        ``bboxes`` (N, 4) int64, or None when the file has none.

    Raises:
        DataError: naming the file, if it is unsafe, not a dict, lacks a key of
            :data:`~.layout.LABEL_REQUIRED` or holds a malformed value.
    """
    label = safe_load_pickle(path)
    if not isinstance(label, dict):
        raise DataError(f"{path}: expected a dict of annotations, got {type(label).__name__}")
    for key in LABEL_REQUIRED:
        if key not in label:
            hint = " (object-deformnet writes it for test only; the paper's preprocess_annos.py adds it)"
            raise DataError(f"{path}: missing key '{key}'{hint if key == 'size' else ''}")
    if not isinstance(label["class_ids"], (list, tuple, np.ndarray)) or np.ndim(label["class_ids"]) != 1:
        raise DataError(f"{path}: key 'class_ids' must be a 1D list of ids, got {describe(label['class_ids'])}")
    n = len(label["class_ids"])
    k = len(CATEGORIES)
    cls = _integer_ids(label, "class_ids", n, path, 1, k, f"1-based integer category ids in [1, {k}]")
    inst = _integer_ids(label, "instance_ids", n, path, 0, BACKGROUND_ID - 1, "integers in [0, 254]")
    if len(np.unique(inst)) != n:
        raise DataError(f"{path}: key 'instance_ids' must be distinct, got {inst.tolist()}")
    out: dict[str, Any] = {
        "category_ids": cls.astype(np.int64) - 1,
        "instance_ids": inst.astype(np.int64),
        "model_names": _model_names(label["model_list"], n, path),
        # validated as write_sample validates them: rotation matrices, positive scales and sizes
        "rotations": _as_written(label_rotations, path, _label_array(label, "rotations", (n, 3, 3), path), n),
        "translations": _label_array(label, "translations", (n, 3), path),
        "scales": _as_written(
            as_finite_array, path, _label_array(label, "scales", (n,), path), "scales", (n,), positive=True
        ),
        "sizes": _as_written(
            as_finite_array, path, _label_array(label, "size", (n, 3), path), "sizes", (n, 3), positive=True
        ),
    }
    if "handle_visibility" in label:
        out["handle_visible"] = _label_array(label, "handle_visibility", (n,), path) != 0
    else:
        out["handle_visible"] = np.ones(n, dtype=bool)
    out["bboxes"] = _label_array(label, "bboxes", (n, 4), path).astype(np.int64) if "bboxes" in label else None
    return out
