"""REAL275 / CAMERA25 / SynthNOCS data in the NOCS on-disk layout: one reader, one writer.

Layout (shared/PAPER_NOTES.md E.1-E.5). A dataset root holds the subsets ``real_test``,
``real_train``, ``val`` and ``train``, each made of folders of images; an image is a
*prefix* such as ``ROOT/real_test/scene_1/0000`` with the files

=================  ======================================================================
``_color.png``     H x W RGB, 8 bit.
``_mask.png``      instance map, 8 bit: 255 = background, else the instance id of
                   ``_meta.txt``; when 3-channel, channel 2 of the cv2 (BGR) image.
``_coord.png``     NOCS map: cv2 BGR -> RGB, /255, then ``z <- 1 - z`` (the files store z
                   flipped); object coordinates are ``nocs - 0.5`` (centred, unit diagonal).
``_depth.png``     uint16 millimetres; a 3-channel CAMERA composite holds
                   ``ch1 * 256 + ch2`` (cv2 BGR indexing) with 32001 meaning "no depth".
``_meta.txt``      one line per object in the map: ``inst_id cls_id model`` (REAL) or
                   ``inst_id cls_id synset model_id`` (CAMERA); ``cls_id`` 0 = distractor.
``_label.pkl``     the preprocessed ground truth (object-deformnet / the paper's code):
                   ``class_ids`` (1-based), ``instance_ids``, ``model_list``, ``bboxes``
                   (y1, x1, y2, x2; y2, x2 exclusive), ``scales`` (m, NOCS -> metric),
                   ``size`` (singular: normalised extents), ``rotations`` (object -> camera),
                   ``translations`` (m), ``poses`` ([s R | t]), ``handle_visibility``.
=================  ======================================================================

Split lists ``<split>_list.txt`` / ``<split>_list_all.txt`` sit at the root with entries
such as ``real_test/scene_1/0000``. Category ids are 1-based on disk and 0-based in
lightproto; this module is the only place that converts them.

Intrinsics are not stored per image: REAL275 uses one camera and CAMERA25 another
(E.3); an image whose path has a folder starting with ``real_`` gets the REAL camera,
every other one the CAMERA camera, unless a camera is given.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._io import atomic_path, atomic_write_bytes, atomic_write_text
from ..errors import DataError, InputError, as_image, as_K, describe
from ..types import CATEGORIES, F64, Camera
from .safe_pickle import dumps_compat, safe_load_pickle

__all__ = [
    "NOCSSample",
    "NOCSDataset",
    "read_sample",
    "write_sample",
    "is_complete",
    "list_split",
    "camera_for_path",
    "CAMERA_FILE",
    "read_camera_file",
    "write_camera_file",
    "encode_nocs",
    "decode_nocs",
    "decode_depth",
    "bboxes_from_instance_map",
    "REAL275_CAMERA",
    "CAMERA25_CAMERA",
    "SPLITS",
    "FILE_SUFFIXES",
    "BACKGROUND_ID",
]

log = logging.getLogger(__name__)

#: Intrinsics of REAL275 (PAPER_NOTES E.3), 640 x 480.
REAL275_CAMERA = Camera(fx=591.0125, fy=590.16775, cx=322.525, cy=244.11084, width=640, height=480)
#: Intrinsics of CAMERA25 (PAPER_NOTES E.3), 640 x 480.
CAMERA25_CAMERA = Camera(fx=577.5, fy=577.5, cx=319.5, cy=239.5, width=640, height=480)
#: The subset folders of the layout (PAPER_NOTES E.1).
SPLITS: tuple[str, ...] = ("real_test", "real_train", "val", "train")
#: The files of one image, by role.
FILE_SUFFIXES: dict[str, str] = {
    "color": "_color.png",
    "mask": "_mask.png",
    "coord": "_coord.png",
    "depth": "_depth.png",
    "meta": "_meta.txt",
    "label": "_label.pkl",
}
#: Instance-map value of background pixels.
BACKGROUND_ID = 255
#: Composite CAMERA depth value that means "no depth" (object-deformnet's load_depth).
_CAMERA_NO_DEPTH = 32001
#: Tolerance on NOCS coordinates outside [-0.5, 0.5] (one 8-bit quantum).
_NOCS_TOL = 1.0 / 255.0
_LABEL_REQUIRED = ("class_ids", "instance_ids", "model_list", "scales", "size", "rotations", "translations")


# ----------------------------------------------------------------------------- sample


@dataclass(frozen=True, eq=False)
class NOCSSample:
    """One image of a NOCS-format dataset with its annotated instances.

    N is the number of annotated instances (entries of ``_label.pkl``), K the number of
    other objects in the instance map (distractors and instances the preprocessing
    dropped).

    Attributes:
        image: (H, W, 3) uint8 RGB.
        camera: the pinhole camera, with ``width`` = W and ``height`` = H.
        path: the image prefix, e.g. ``ROOT/real_test/scene_1/0000``.
        category_ids: (N,) int64, 0-based indices into ``CATEGORIES``.
        instance_ids: (N,) int64, the values of the instances in the instance map.
        model_names: the N model names (REAL instance names, CAMERA model ids).
        rotations: (N, 3, 3) float64, object -> camera.
        translations: (N, 3) float64, metres, camera frame.
        scales: (N,) float64, metres: NOCS -> metric scale, the metric box diagonal.
        sizes: (N, 3) float64, box extents along object x, y, z in units of the scale
            (normalised, norm close to 1).
        masks: (N, H, W) bool; an instance without pixels has an all-False mask.
        handle_visible: (N,) bool; True where the file has no ``handle_visibility``.
        bboxes: (N, 4) int64 (y1, x1, y2, x2), y2 and x2 exclusive, as in ``_label.pkl``.
        ignore_mask: (H, W) bool, pixels of the K other objects: neither a target nor
            background (a training loss should skip them).
        unlabeled_ids: (K,) int64, instance-map values without a ``_label.pkl`` entry.
        unlabeled_category_ids: (K,) int64, their 0-based category from ``_meta.txt``;
            -1 for distractors (class 0) and ids that ``_meta.txt`` does not list.
        depth: (H, W) float64 metres (0 = no depth), or None when not requested.
        nocs: (H, W, 3) float64 object coordinates (centred, unit diagonal, i.e. the
            stored NOCS value - 0.5), NaN on background pixels; or None when not requested.
    """

    image: NDArray[np.uint8]
    camera: Camera
    path: str
    category_ids: NDArray[np.int64]
    instance_ids: NDArray[np.int64]
    model_names: tuple[str, ...]
    rotations: F64
    translations: F64
    scales: F64
    sizes: F64
    masks: NDArray[np.bool_]
    handle_visible: NDArray[np.bool_]
    bboxes: NDArray[np.int64]
    ignore_mask: NDArray[np.bool_]
    unlabeled_ids: NDArray[np.int64]
    unlabeled_category_ids: NDArray[np.int64]
    depth: F64 | None = None
    nocs: F64 | None = None

    def __post_init__(self) -> None:
        image = as_image(self.image, "image", min_size=1)
        H, W = image.shape[:2]
        n = len(np.asarray(self.category_ids))
        shapes = {
            "instance_ids": (n,),
            "rotations": (n, 3, 3),
            "translations": (n, 3),
            "scales": (n,),
            "sizes": (n, 3),
            "masks": (n, H, W),
            "handle_visible": (n,),
            "bboxes": (n, 4),
            "ignore_mask": (H, W),
        }
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise InputError(f"{name} must have shape {shape} for {n} instances in a {W}x{H} image, got {got}")
        if len(self.model_names) != n:
            raise InputError(f"model_names must have {n} entries, got {len(self.model_names)}")
        if np.shape(self.unlabeled_ids) != np.shape(self.unlabeled_category_ids):
            raise InputError(
                "unlabeled_category_ids must match unlabeled_ids, got shapes "
                f"{np.shape(self.unlabeled_category_ids)} and {np.shape(self.unlabeled_ids)}"
            )
        if self.depth is not None and np.shape(self.depth) != (H, W):
            raise InputError(f"depth must be ({H}, {W}), got {describe(self.depth)}")
        if self.nocs is not None and np.shape(self.nocs) != (H, W, 3):
            raise InputError(f"nocs must be ({H}, {W}, 3), got {describe(self.nocs)}")

    @property
    def num_instances(self) -> int:
        """N, the number of annotated instances."""
        return int(len(self.category_ids))

    @property
    def categories(self) -> tuple[str, ...]:
        """The N category names."""
        return tuple(CATEGORIES[int(c)] for c in self.category_ids)

    @property
    def metric_sizes(self) -> F64:
        """(N, 3) float64 metres: ``scales * sizes``, the metric box extents."""
        return self.scales[:, None] * self.sizes

    @property
    def sRTs(self) -> F64:
        """(N, 4, 4) float64 ``[[s R, t], [0, 0, 0, 1]]``, the NOCS evaluation pose."""
        T = np.zeros((self.num_instances, 4, 4))
        T[:, :3, :3] = self.scales[:, None, None] * self.rotations
        T[:, :3, 3] = self.translations
        T[:, 3, 3] = 1.0
        return T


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


def bboxes_from_instance_map(instance_map: ArrayLike, instance_ids: ArrayLike) -> NDArray[np.int64]:
    """Tight 2D boxes of instances in an instance map, in the NOCS order.

    Args:
        instance_map: (H, W) integer instance map.
        instance_ids: (N,) ids to box.

    Returns:
        (N, 4) int64 (y1, x1, y2, x2) with y2, x2 exclusive; (0, 0, 0, 0) for an id
        without pixels.

    Example:
        >>> m = np.full((4, 5), 255, np.uint8); m[1:3, 2:5] = 7
        >>> bboxes_from_instance_map(m, [7, 9])
        array([[1, 2, 3, 5],
               [0, 0, 0, 0]])
    """
    m = np.asarray(instance_map)
    ids = np.asarray(instance_ids, dtype=np.int64).reshape(-1)
    masks = m[None] == ids[:, None, None]
    rows, cols = masks.any(axis=2), masks.any(axis=1)
    H, W = m.shape
    y1, x1 = rows.argmax(axis=1), cols.argmax(axis=1)
    y2, x2 = H - rows[:, ::-1].argmax(axis=1), W - cols[:, ::-1].argmax(axis=1)
    out = np.stack([y1, x1, y2, x2], axis=1).astype(np.int64)
    out[~rows.any(axis=1)] = 0
    return out


# ------------------------------------------------------------------------ camera


def camera_for_path(path: str | os.PathLike[str]) -> Camera:
    """The dataset camera of an image: REAL275 when a folder of its path starts with ``real_``.

    The paper's code tests ``"real_" in path``; this tests folder names, so that a root
    such as ``/home/real_data/CAMERA`` does not turn CAMERA images into REAL ones.

    Example:
        >>> camera_for_path("NOCS/real_test/scene_1/0000").fx, camera_for_path("NOCS/val/00000/0000").fx
        (591.0125, 577.5)
    """
    parts = Path(path).parts[:-1]
    return REAL275_CAMERA if any(p.startswith("real_") for p in parts) else CAMERA25_CAMERA


#: Name of the optional per-dataset intrinsics file: JSON ``{"fx", "fy", "cx", "cy", "width", "height"}``
#: in pixels. REAL275 and CAMERA25 have none (their cameras are fixed by subset); SynthNOCS writes one.
CAMERA_FILE = "camera.json"


def write_camera_file(folder: str | os.PathLike[str], camera: Camera) -> None:
    """Write ``folder/camera.json`` (atomically) so that :class:`NOCSDataset` uses this camera."""
    atomic_write_text(Path(folder) / CAMERA_FILE, json.dumps(camera.to_dict(), indent=2) + "\n")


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


def _as_camera(camera: Any) -> Camera | None:
    if camera is None or isinstance(camera, Camera):
        return camera
    return Camera.from_K(as_K(camera, "camera"))


def _default_camera(path: Path, width: int, height: int) -> Camera:
    cam = camera_for_path(path)
    if (cam.width, cam.height) == (width, height):
        return cam
    log.debug("%s: %dx%d image, rescaling the %dx%d dataset camera", path, width, height, cam.width, cam.height)
    return cam.resized(width, height)


def _camera_with_size(camera: Camera, width: int, height: int, source: str) -> Camera:
    if camera.width is None or camera.height is None:
        return Camera(camera.fx, camera.fy, camera.cx, camera.cy, width, height)
    if (camera.width, camera.height) != (width, height):
        raise DataError(
            f"{source}: image is {width}x{height} but the camera is for {camera.width}x{camera.height}; "
            "give NOCSDataset a camera for this image size"
        )
    return camera


# ------------------------------------------------------------------------ writing


def _prefix_path(prefix: Any) -> Path:
    if not isinstance(prefix, (str, os.PathLike)):
        raise InputError(f"prefix must be a path such as 'OUT/train/00000/0003', got {describe(prefix)}")
    s = os.fspath(prefix)
    if not s or s.endswith(("/", os.sep)):
        raise InputError(f"prefix must name an image (e.g. 'OUT/train/00000/0003'), got {s!r}")
    for suffix in FILE_SUFFIXES.values():
        if s.endswith(suffix):
            raise InputError(f"prefix must not include the file suffix, got {s!r}; use {s[: -len(suffix)]!r}")
    return Path(s)


def _file(prefix: Path, role: str) -> Path:
    return Path(str(prefix) + FILE_SUFFIXES[role])


def is_complete(prefix: str | os.PathLike[str]) -> bool:
    """Whether the sample at ``prefix`` is complete, i.e. its ``_label.pkl`` exists.

    :func:`write_sample` writes ``_label.pkl`` last (and removes an old one first), so
    an interrupted write never looks complete.
    """
    return _file(_prefix_path(prefix), "label").is_file()


def _int_vector(x: Any, name: str, n: int | None, low: int, high: int) -> NDArray[np.int64]:
    a = np.asarray(x)
    if a.size == 0:
        a = a.reshape(0)
    if a.ndim != 1 or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        raise InputError(f"{name} must be a 1D integer array, got {describe(x)}")
    if n is not None and a.shape[0] != n:
        raise InputError(f"{name} must have {n} entries (one per instance), got {a.shape[0]}")
    a = a.astype(np.int64)
    if a.size and (a.min() < low or a.max() > high):
        raise InputError(f"{name} must be integers in [{low}, {high}], got values {sorted(set(a.tolist()))}")
    return a


def _float_array(x: Any, name: str, shape: tuple[int, ...], positive: bool = False) -> F64:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a float array of shape {shape}, got {describe(x)}") from None
    if a.size == 0 and 0 in shape:
        a = a.reshape(shape)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} must be finite, got NaN or inf")
    if positive and a.size and a.min() <= 0:
        raise InputError(f"{name} must be > 0, got minimum {a.min():.6g}")
    return a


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


#: Largest ``|R R^T - I|`` entry of a label rotation, on writing and on reading alike
#: (float32 storage keeps about 1e-7; the field's labels are orthonormalised to far below this).
_ROTATION_ATOL = 1e-3


def _rotations(x: Any, n: int) -> F64:
    R = _float_array(x, "rotations", (n, 3, 3))
    if n:
        err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = np.flatnonzero((err > _ROTATION_ATOL) | (det < 0))
        if bad.size:
            raise InputError(
                f"rotations must be (N, 3, 3) rotation matrices (orthonormal, det +1), got instance {int(bad[0])} "
                f"with |R R^T - I| = {err[bad[0]]:.3g}, det = {det[bad[0]]:.3g}"
            )
    return R


def _depth_mm(depth: Any, shape: tuple[int, int]) -> NDArray[np.uint16]:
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


def _imwrite(path: Path, img: NDArray[Any]) -> None:
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise DataError(f"{path}: cv2.imwrite failed")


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
    """Write one image and its ground truth in the NOCS layout read by :class:`NOCSDataset`.

    Writes ``prefix + "_color.png"``, ``"_mask.png"``, ``"_coord.png"`` (if ``nocs``),
    ``"_depth.png"`` (if ``depth``), ``"_meta.txt"`` and, last, ``"_label.pkl"``. Every
    file is written atomically; an existing ``_label.pkl`` is removed first, so the
    sample is complete (:func:`is_complete`) exactly when all its files are new.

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
    base = _prefix_path(prefix)
    img = as_image(image, "image", min_size=1)
    H, W = img.shape[:2]
    imap = np.asarray(instance_map)
    if imap.shape != (H, W) or imap.dtype != np.uint8:
        raise InputError(f"instance_map must be ({H}, {W}) uint8 like the image, got {describe(instance_map)}")
    cat = _int_vector(category_ids, "category_ids", None, 0, len(CATEGORIES) - 1)
    n = len(cat)
    inst = _int_vector(instance_ids, "instance_ids", n, 0, BACKGROUND_ID - 1)
    names = _names(model_names, "model_names", n)
    R = _rotations(rotations, n)
    t = _float_array(translations, "translations", (n, 3))
    s = _float_array(scales, "scales", (n,), positive=True)
    sz = _float_array(sizes, "sizes", (n, 3), positive=True)
    if handle_visible is None:
        hv = np.ones(n, dtype=bool)
    else:
        hv_raw = np.asarray(handle_visible)
        if hv_raw.shape != (n,) or not np.isin(hv_raw, (0, 1)).all():
            raise InputError(f"handle_visible must be (N,) = ({n},) bool, got {describe(handle_visible)}")
        hv = hv_raw.astype(bool)
    d_ids = _int_vector(distractor_ids, "distractor_ids", None, 0, BACKGROUND_ID - 1)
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

    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = s[:, None, None] * R
    poses[:, :3, 3] = t
    poses[:, 3, 3] = 1.0
    label = {
        "class_ids": [int(c) + 1 for c in cat],
        "instance_ids": [int(i) for i in inst],
        "model_list": names,
        "bboxes": bboxes_from_instance_map(imap, inst).astype(np.int32),
        "scales": s.astype(np.float32),
        "size": sz.astype(np.float32),
        "rotations": R.astype(np.float32),
        "translations": t.astype(np.float32),
        "poses": poses.astype(np.float32),
        "handle_visibility": hv.astype(np.int32),
    }
    meta_rows = sorted(
        [(int(i), int(c) + 1, m) for i, c, m in zip(inst, cat, names, strict=True)]
        + [(int(i), 0, m) for i, m in zip(d_ids, d_names, strict=True)]
    )
    meta = "".join(f"{i} {c} {m}\n" for i, c, m in meta_rows)

    label_path = _file(base, "label")
    try:
        label_path.unlink(missing_ok=True)
        _imwrite(_file(base, "color"), np.ascontiguousarray(img[..., ::-1]))
        _imwrite(_file(base, "mask"), np.ascontiguousarray(imap))
        if coord is not None:
            _imwrite(_file(base, "coord"), coord)
        if depth_mm is not None:
            _imwrite(_file(base, "depth"), np.ascontiguousarray(depth_mm))
        atomic_write_text(_file(base, "meta"), meta)
        atomic_write_bytes(label_path, dumps_compat(label))
    except OSError as e:
        raise DataError(f"{e.filename or base}: cannot write sample {str(base)!r} ({e.strerror or e})") from None


# ------------------------------------------------------------------------ reading


def _imread(path: Path, flags: int) -> NDArray[Any]:
    """Decode a dataset image, refusing one whose header declares more than MAX_IMAGE_PIXELS pixels."""
    from ..imageio import check_pixel_limit, decode_quietly

    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        data = path.read_bytes()
        check_pixel_limit(data, str(path))
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e})") from None
    except InputError as e:
        raise DataError(f"{path}: {e}") from None
    img = decode_quietly(data, flags)
    if img is None:
        raise DataError(f"{path}: cannot decode the image (corrupt or not a PNG)")
    return img


def _read_color(path: Path) -> NDArray[np.uint8]:
    import cv2

    img = _imread(path, cv2.IMREAD_COLOR)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit colour image, got {describe(img)}")
    return np.ascontiguousarray(img[..., ::-1])


def _read_instance_map(path: Path, shape: tuple[int, int]) -> NDArray[np.uint8]:
    import cv2

    m = _imread(path, cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        if m.shape[2] < 3:
            raise DataError(f"{path}: expected a 1- or 3-channel instance map, got {describe(m)}")
        m = m[..., 2]
    if m.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit instance map (255 = background), got {describe(m)}")
    if m.shape != shape:
        raise DataError(f"{path}: instance map is {m.shape[1]}x{m.shape[0]}, the colour image {shape[1]}x{shape[0]}")
    return np.ascontiguousarray(m)


def _read_meta(path: Path) -> dict[int, int]:
    """``_meta.txt`` -> {instance id: 1-based class id (0 = distractor)}."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e})") from None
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


def _label_array(label: dict[str, Any], key: str, shape: tuple[int, ...], path: Path, dtype: Any) -> NDArray[Any]:
    try:
        a = np.asarray(label[key], dtype=dtype)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int such as 10**400
        raise DataError(f"{path}: key '{key}' must be numeric, got {describe(label[key])}") from None
    if a.size == int(np.prod(shape)) and a.shape != shape:
        a = a.reshape(shape)  # e.g. scales stored as (N, 1), or an empty list
    if a.shape != shape:
        raise DataError(f"{path}: key '{key}' must have shape {shape}, got {a.shape}")
    if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
        raise DataError(f"{path}: key '{key}' holds NaN or inf")
    return a


def _model_names(v: Any, n: int, path: Path) -> tuple[str, ...]:
    if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple, np.ndarray)) or len(v) != n:
        raise DataError(f"{path}: key 'model_list' must be a list of {n} names, got {describe(v)}")
    bad = [describe(x) for x in v if not isinstance(x, (str, bytes))]
    if bad:
        raise DataError(f"{path}: key 'model_list' must hold names (str), got {bad[0]}")
    return tuple(x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x) for x in v)


def _as_written(check: Any, path: Path, *args: Any, **kwargs: Any) -> Any:
    """Run one of :func:`write_sample`'s checks on read data; its InputError becomes a DataError naming the file."""
    try:
        return check(*args, **kwargs)
    except InputError as e:
        raise DataError(f"{path}: {e}") from None


def _read_label(path: Path) -> dict[str, Any]:
    label = safe_load_pickle(path)
    if not isinstance(label, dict):
        raise DataError(f"{path}: expected a dict of annotations, got {type(label).__name__}")
    for key in _LABEL_REQUIRED:
        if key not in label:
            hint = " (object-deformnet writes it for test only; the paper's preprocess_annos.py adds it)"
            raise DataError(f"{path}: missing key '{key}'{hint if key == 'size' else ''}")
    if not isinstance(label["class_ids"], (list, tuple, np.ndarray)) or np.ndim(label["class_ids"]) != 1:
        raise DataError(f"{path}: key 'class_ids' must be a 1D list of ids, got {describe(label['class_ids'])}")
    cls = _label_array(label, "class_ids", (len(label["class_ids"]),), path, np.float64)
    n = len(cls)
    if n and (cls.min() < 1 or cls.max() > len(CATEGORIES) or not np.all(cls == np.round(cls))):
        raise DataError(
            f"{path}: key 'class_ids' must be 1-based integer category ids in [1, {len(CATEGORIES)}], "
            f"got {cls.tolist()}"
        )
    inst = _label_array(label, "instance_ids", (n,), path, np.float64)
    if n and (inst.min() < 0 or inst.max() >= BACKGROUND_ID or not np.all(inst == np.round(inst))):
        raise DataError(f"{path}: key 'instance_ids' must be integers in [0, 254], got {inst.tolist()}")
    if len(np.unique(inst)) != n:
        raise DataError(f"{path}: key 'instance_ids' must be distinct, got {inst.tolist()}")
    out: dict[str, Any] = {
        "category_ids": cls.astype(np.int64) - 1,
        "instance_ids": inst.astype(np.int64),
        "model_names": _model_names(label["model_list"], n, path),
        # validated as write_sample validates them: rotation matrices, positive scales and sizes
        "rotations": _as_written(_rotations, path, _label_array(label, "rotations", (n, 3, 3), path, np.float64), n),
        "translations": _label_array(label, "translations", (n, 3), path, np.float64),
        "scales": _as_written(
            _float_array, path, _label_array(label, "scales", (n,), path, np.float64), "scales", (n,), positive=True
        ),
        "sizes": _as_written(
            _float_array, path, _label_array(label, "size", (n, 3), path, np.float64), "sizes", (n, 3), positive=True
        ),
    }
    if "handle_visibility" in label:
        out["handle_visible"] = _label_array(label, "handle_visibility", (n,), path, np.float64) != 0
    else:
        out["handle_visible"] = np.ones(n, dtype=bool)
    out["bboxes"] = (
        _label_array(label, "bboxes", (n, 4), path, np.float64).astype(np.int64) if "bboxes" in label else None
    )
    return out


def read_sample(
    prefix: str | os.PathLike[str],
    *,
    camera: Camera | ArrayLike | None = None,
    with_nocs: bool = False,
    with_depth: bool = False,
) -> NOCSSample:
    """Read one image of a NOCS-format dataset.

    Args:
        prefix: the image prefix, e.g. ``ROOT/real_test/scene_1/0000``.
        camera: a :class:`Camera` or (3, 3) K; a camera without width and height gets the
            image's, one with another size is refused. None picks REAL275's or CAMERA25's
            by the path (:func:`camera_for_path`), rescaled with :meth:`Camera.resized`
            when the image is not 640 x 480 (e.g. a downsampled copy).
        with_nocs: also read ``_coord.png`` into ``nocs``.
        with_depth: also read ``_depth.png`` into ``depth``.

    Returns:
        The :class:`NOCSSample`.

    Raises:
        DataError: naming the file, if a needed file is missing, unreadable, of the
            wrong size or malformed, or ``_label.pkl`` is unsafe or lacks a key.
        InputError: if ``prefix`` or ``camera`` is not valid.

    Note:
        Objects in the instance map without a ``_label.pkl`` entry are not targets: the
        preprocessing drops distractors (class 0 in ``_meta.txt``), instances with fewer
        than 64 valid depth pixels and a few models (PAPER_NOTES E.4). They come back in
        ``unlabeled_ids`` / ``unlabeled_category_ids`` and ``ignore_mask``. A label entry
        whose id has no pixels gets an empty mask. A label without ``bboxes`` gets them
        from the instance map; ``handle_visibility`` defaults to visible.
    """
    base = _prefix_path(prefix)
    cam = _as_camera(camera)
    label = _read_label(_file(base, "label"))
    image = _read_color(_file(base, "color"))
    H, W = image.shape[:2]
    imap = _read_instance_map(_file(base, "mask"), (H, W))
    meta = _read_meta(_file(base, "meta"))
    inst = label["instance_ids"]
    masks = imap[None] == inst[:, None, None].astype(np.uint8)
    present = np.unique(imap)
    other = np.setdiff1d(present[present != BACKGROUND_ID].astype(np.int64), inst)
    other_cls = np.array([meta.get(int(i), 0) - 1 for i in other], dtype=np.int64)
    ignore = np.isin(imap, other.astype(np.uint8))
    for i in inst[~masks.any(axis=(1, 2))]:
        log.debug("%s: labelled instance %d has no pixels in the mask", base, int(i))
    bboxes = label["bboxes"] if label["bboxes"] is not None else bboxes_from_instance_map(imap, inst)
    depth = None
    if with_depth:
        import cv2

        p = _file(base, "depth")
        raw = _imread(p, cv2.IMREAD_UNCHANGED)
        if (
            raw.shape[:2] != (H, W)
            or (raw.ndim == 2 and raw.dtype != np.uint16)
            or (raw.ndim == 3 and raw.shape[2] < 3)
        ):
            raise DataError(f"{p}: expected ({H}, {W}) uint16 mm or a 3-channel CAMERA composite, got {describe(raw)}")
        depth = decode_depth(raw)
    nocs = None
    if with_nocs:
        import cv2

        p = _file(base, "coord")
        raw = _imread(p, cv2.IMREAD_COLOR)
        if raw.shape[:2] != (H, W) or raw.dtype != np.uint8:
            raise DataError(f"{p}: expected a ({H}, {W}, 3) 8-bit NOCS map, got {describe(raw)}")
        nocs = decode_nocs(raw)
        nocs[imap == BACKGROUND_ID] = np.nan
    if cam is None:
        cam = _default_camera(base, W, H)
    else:
        cam = _camera_with_size(cam, W, H, str(_file(base, "color")))
    return NOCSSample(
        image=image,
        camera=cam,
        path=str(base),
        category_ids=label["category_ids"],
        instance_ids=inst,
        model_names=label["model_names"],
        rotations=label["rotations"],
        translations=label["translations"],
        scales=label["scales"],
        sizes=label["sizes"],
        masks=masks,
        handle_visible=label["handle_visible"],
        bboxes=bboxes,
        ignore_mask=ignore,
        unlabeled_ids=other,
        unlabeled_category_ids=other_cls,
        depth=depth,
        nocs=nocs,
    )


# ------------------------------------------------------------------------ dataset


def _read_list(path: Path, root: Path, split: str) -> list[str]:
    try:
        lines = path.read_text(encoding="utf-8").split()
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e})") from None
    out = []
    for entry in lines:
        rel = entry.strip().strip("/")
        for suffix in FILE_SUFFIXES.values():
            if rel.endswith(suffix):
                rel = rel[: -len(suffix)]
        first = rel.split("/", 1)[0]
        out.append(str(root / rel) if first == split else str(root / split / rel))
    return out


def list_split(root: str | os.PathLike[str], split: str | None = None) -> list[str]:
    """The image prefixes of a split, without opening any image file.

    Args:
        root: the dataset root (holding ``real_test/``, ``train/``, ... and the list
            files), or, with ``split=None``, any folder of images.
        split: a subset folder name (``real_test``, ``real_train``, ``val``, ``train``, or
            any other folder under ``root``); None takes every image under ``root``.

    Returns:
        Prefixes as str. With a split: the entries of ``ROOT/<split>_list.txt`` (the
        images the preprocessing kept, each with a ``_label.pkl``), else of
        ``ROOT/<split>_list_all.txt``, else the sorted ``*_color.png`` found under
        ``ROOT/<split>``. With ``split=None``: the sorted ``*_color.png`` under ``root``
        at any depth (a flat SynthNOCS folder, or one scene).

    Raises:
        InputError: if ``root`` is not a folder, or ``split`` has neither a folder nor
            a list file.
    """
    if not isinstance(root, (str, os.PathLike)):
        raise InputError(f"root must be a dataset folder path, got {describe(root)}")
    r = Path(root)
    if not r.is_dir():
        raise InputError(f"root must be an existing dataset folder, got {str(r)!r}")
    if split is None:
        base = r
    else:
        if not isinstance(split, str) or not split or "/" in split or split in (".", ".."):
            raise InputError(f"split must be a subset folder name such as {list(SPLITS)}, got {split!r}")
        for name in (f"{split}_list.txt", f"{split}_list_all.txt"):
            if (r / name).is_file():
                log.info("%s: reading the image list %s", r, name)
                return _read_list(r / name, r, split)
        base = r / split
        if not base.is_dir():
            have = sorted(p.name for p in r.iterdir() if p.is_dir())
            raise InputError(
                f"split must be a subset of {str(r)!r} (a folder or a {split}_list.txt), got {split!r}; "
                f"folders there: {have}"
            )
    suffix = FILE_SUFFIXES["color"]
    found = sorted(str(p)[: -len(suffix)] for p in base.rglob("*" + suffix) if not p.name.startswith("."))
    log.info("%s: found %d images by directory walk", base, len(found))
    return found


class NOCSDataset:
    """REAL275, CAMERA25 and SynthNOCS folders in the NOCS layout, read lazily.

    Opening lists the images (a list file or a directory walk) and reads nothing else;
    ``ds[i]`` reads image ``i`` (:func:`read_sample`).

    Args:
        root: the dataset root, or a folder of images with ``split=None``.
        split: ``"real_test"``, ``"real_train"``, ``"val"``, ``"train"`` (or another
            subset folder); None for every image under ``root`` (see :func:`list_split`).
        with_nocs: read the NOCS maps into ``sample.nocs``.
        with_depth: read the depth images into ``sample.depth``.
        camera: a :class:`Camera` or (3, 3) K for every image; None reads the
            dataset's ``camera.json`` (:data:`CAMERA_FILE`, in the split folder or the root;
            written by SynthNOCS), and without one picks REAL275's or CAMERA25's per image
            by its path (:func:`camera_for_path`).

    Attributes:
        paths: the image prefixes (str), in order.

    Raises:
        InputError: for a missing root, an unknown split or a bad camera.

    Usage (on a REAL275 copy; the tests build small folders with :func:`write_sample`)::

        ds = NOCSDataset("/data/NOCS", split="real_test")   # reads real_test_list.txt only
        sample = ds[0]              # NOCSSample: image (480, 640, 3), camera fx 591.0125, ...
        for sample in ds: ...
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str | None = None,
        with_nocs: bool = False,
        with_depth: bool = False,
        camera: Camera | ArrayLike | None = None,
    ) -> None:
        self.root = Path(root) if isinstance(root, (str, os.PathLike)) else root
        self.split = split
        self.with_nocs = bool(with_nocs)
        self.with_depth = bool(with_depth)
        self.camera = _as_camera(camera)
        self.paths: list[str] = list_split(root, split)
        if self.camera is None:
            self.camera = read_camera_file(self.root, split)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> NOCSSample:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise InputError(f"index must be an int, got {describe(index)}")
        n = len(self.paths)
        i = int(index)
        if not -n <= i < n:
            raise IndexError(f"index {i} out of range for a dataset of {n} images")
        return read_sample(self.paths[i % n], camera=self.camera, with_nocs=self.with_nocs, with_depth=self.with_depth)

    def __iter__(self) -> Iterator[NOCSSample]:
        for i in range(len(self.paths)):
            yield self[i]

    def __repr__(self) -> str:
        return f"NOCSDataset(root={str(self.root)!r}, split={self.split!r}, images={len(self.paths)})"
