"""The NOCS on-disk layout: file names, split lists, cameras by path, what makes a sample complete.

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

A sample is *complete* when its ``_label.pkl`` exists (:func:`is_complete`): the writer
writes it last and removes an old one first, and the field's preprocessing writes it only
for the images it keeps. Directory walks (:func:`list_split` without a list file) list
complete samples only, so an interrupted writer's half-written image is never read.

Split lists ``<split>_list.txt`` / ``<split>_list_all.txt`` sit at the root with entries
such as ``real_test/scene_1/0000``. Category ids are 1-based on disk and 0-based in
lightproto; the reader and the writer of this package are the only places that convert them.

Intrinsics are not stored per image: REAL275 uses one camera and CAMERA25 another
(E.3); an image whose path has a folder starting with ``real_`` gets the REAL camera,
every other one the CAMERA camera, unless a camera is given. A dataset may carry its own
camera in :data:`CAMERA_FILE` (SynthNOCS writes one).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import DataError, InputError, describe
from ...types import F64, Camera
from ...validation import as_finite_array

__all__ = [
    "REAL275_CAMERA",
    "CAMERA25_CAMERA",
    "SPLITS",
    "FILE_SUFFIXES",
    "BACKGROUND_ID",
    "CAMERA_FILE",
    "camera_for_path",
    "is_complete",
    "list_split",
    "bboxes_from_instance_map",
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
#: Name of the optional per-dataset intrinsics file: JSON ``{"fx", "fy", "cx", "cy", "width", "height"}``
#: in pixels. REAL275 and CAMERA25 have none (their cameras are fixed by subset); SynthNOCS writes one.
CAMERA_FILE = "camera.json"
#: The ``_label.pkl`` keys a reader needs (``bboxes`` and ``handle_visibility`` have defaults).
LABEL_REQUIRED = ("class_ids", "instance_ids", "model_list", "scales", "size", "rotations", "translations")
#: Largest ``|R R^T - I|`` entry of a label rotation, on writing and on reading alike
#: (float32 storage keeps about 1e-7; the field's labels are orthonormalised to far below this).
ROTATION_ATOL = 1e-3


# ------------------------------------------------------------------------ file naming


def _file_suffix(name: str) -> str | None:
    """The :data:`FILE_SUFFIXES` entry that ``name`` ends with, or None."""
    return next((suffix for suffix in FILE_SUFFIXES.values() if name.endswith(suffix)), None)


def prefix_path(prefix: Any) -> Path:
    """Validate an image prefix (a path without a file suffix) and return it as a Path.

    Raises:
        InputError: if ``prefix`` is not a path, names a folder or ends with a file suffix.
    """
    if not isinstance(prefix, (str, os.PathLike)):
        raise InputError(f"prefix must be a path such as 'OUT/train/00000/0003', got {describe(prefix)}")
    s = os.fspath(prefix)
    if not s or s.endswith(("/", os.sep)):
        raise InputError(f"prefix must name an image (e.g. 'OUT/train/00000/0003'), got {s!r}")
    suffix = _file_suffix(s)
    if suffix is not None:
        raise InputError(f"prefix must not include the file suffix, got {s!r}; use {s[: -len(suffix)]!r}")
    return Path(s)


def sample_file(prefix: Path, role: str) -> Path:
    """The file of ``prefix`` with a role of :data:`FILE_SUFFIXES`, e.g. ``"label"`` -> ``PREFIX_label.pkl``."""
    return Path(str(prefix) + FILE_SUFFIXES[role])


def is_complete(prefix: str | os.PathLike[str]) -> bool:
    """Whether the sample at ``prefix`` is complete, i.e. its ``_label.pkl`` exists.

    :func:`~lightproto.data.nocs.write_sample` writes ``_label.pkl`` last (and removes an
    old one first), so an interrupted write never looks complete.
    """
    return _has_label(prefix_path(prefix))


def _has_label(prefix: Path) -> bool:
    """The completeness check of a validated prefix (the label is the marker: the writer writes it last)."""
    return sample_file(prefix, "label").is_file()


def read_file_bytes(path: Path) -> bytes:
    """The bytes of a dataset file.

    Raises:
        DataError: naming the file, if it is missing or cannot be read.
    """
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e})") from None


# ------------------------------------------------------------------------ split lists


def _read_list(path: Path, root: Path, split: str) -> list[str]:
    lines = read_file_bytes(path).decode("utf-8").split()
    out = []
    for entry in lines:
        rel = entry.strip().strip("/")
        suffix = _file_suffix(rel)
        if suffix is not None:
            rel = rel[: -len(suffix)]
        first = rel.split("/", 1)[0]
        out.append(str(root / rel) if first == split else str(root / split / rel))
    return out


def _walk_complete(base: Path) -> list[str]:
    """The sorted prefixes of the complete samples under ``base`` (any depth), by their colour image.

    An image without its ``_label.pkl`` is a write that was interrupted (or an image the
    preprocessing dropped, which has nothing to read either): it is skipped, and logged.
    """
    suffix = FILE_SUFFIXES["color"]
    found = sorted(str(p)[: -len(suffix)] for p in base.rglob("*" + suffix) if not p.name.startswith("."))
    complete, incomplete = [], []
    for p in found:
        (complete if _has_label(Path(p)) else incomplete).append(p)
    if incomplete:
        log.warning(
            "%s: skipped %d of %d images without %s (an interrupted write, or not preprocessed), e.g. %s",
            base, len(incomplete), len(found), FILE_SUFFIXES["label"], incomplete[0],
        )
    log.info("%s: found %d complete images by directory walk", base, len(complete))
    return complete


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
        ``ROOT/<split>_list_all.txt``, else the sorted complete images (:func:`is_complete`)
        found under ``ROOT/<split>``. With ``split=None``: the sorted complete images under
        ``root`` at any depth (a flat SynthNOCS folder, or one scene). A walk finds images
        by their ``*_color.png`` and skips those without a ``_label.pkl`` (half-written).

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
        return _walk_complete(r)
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
    return _walk_complete(base)


# ------------------------------------------------------------------------ cameras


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


# ------------------------------------------------------------------------ label contract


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


def srt_matrices(scales: F64, rotations: F64, translations: F64) -> F64:
    """The label's ``poses``: (N, 4, 4) float64 ``[[s R, t], [0, 0, 0, 1]]`` from (N,), (N, 3, 3), (N, 3).

    Example:
        >>> srt_matrices(np.array([2.0]), np.eye(3)[None], np.array([[0.0, 0.0, 1.0]]))[0, :3]
        array([[2., 0., 0., 0.],
               [0., 2., 0., 0.],
               [0., 0., 2., 1.]])
    """
    T = np.zeros((len(scales), 4, 4))
    T[:, :3, :3] = scales[:, None, None] * rotations
    T[:, :3, 3] = translations
    T[:, 3, 3] = 1.0
    return T


def label_rotations(x: Any, n: int) -> F64:
    """``x`` as (n, 3, 3) float64 rotation matrices, within :data:`ROTATION_ATOL` of orthonormal.

    Raises:
        InputError: for another shape, NaN or inf, or a matrix that is not a rotation.
    """
    R = as_finite_array(x, "rotations", (n, 3, 3))
    if n:
        err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = np.flatnonzero((err > ROTATION_ATOL) | (det < 0))
        if bad.size:
            raise InputError(
                f"rotations must be (N, 3, 3) rotation matrices (orthonormal, det +1), got instance {int(bad[0])} "
                f"with |R R^T - I| = {err[bad[0]]:.3g}, det = {det[bad[0]]:.3g}"
            )
    return R
