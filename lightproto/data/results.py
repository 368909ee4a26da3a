"""Per-image result pickles in the field's ``results_*.pkl`` layout (NOCS / object-deformnet).

One pickle per image holds a dict (shared/PAPER_NOTES.md D.6, E.5; METRICS.md section 1):

========================  ==========  =====================================================
key                       shape       meaning
========================  ==========  =====================================================
``gt_class_ids``          (N,) int    1-based category ids (1 bottle ... 6 mug)
``gt_RTs``                (N, 4, 4)   ``[[s R, t], [0, 0, 0, 1]]``, camera <- object, t in m
``gt_scales``             (N, 3)      normalised box extents ("sizes", norm close to 1)
``gt_handle_visibility``  (N,)        0/1 (read for mugs only); optional
``gt_bboxes``             (N, 4)      2D boxes (y1, x1, y2, x2); optional
``pred_class_ids``        (M,) int    1-based; must be an integer dtype
``pred_RTs``              (M, 4, 4)   as ``gt_RTs``
``pred_scales``           (M, 3)      predicted normalised sizes
``pred_scores``           (M,)        confidences; optional
``pred_bboxes``           (M, 4)      optional; LaPose asserts no row is all zero
``image_path``, ``image_id``          optional identification
========================  ==========  =====================================================

Records are plain dicts at this boundary (the field's format); lightproto's metrics
consume them as they are.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import atomic_write_bytes
from ..errors import DataError, InputError, describe
from .safe_pickle import dumps_compat, safe_load_pickle

if TYPE_CHECKING:  # pragma: no cover
    from .nocs import NOCSSample

__all__ = ["result_filename", "write_result", "read_results", "record_from_sample", "REQUIRED_KEYS"]

#: Keys every record must have.
REQUIRED_KEYS: tuple[str, ...] = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_RTs", "pred_scales")
#: Per-instance trailing shapes of the array keys, by prefix ("gt" counts N, "pred" M).
_SHAPES: dict[str, tuple[int, ...]] = {
    "class_ids": (),
    "RTs": (4, 4),
    "scales": (3,),
    "handle_visibility": (),
    "bboxes": (4,),
    "scores": (),
}


def result_filename(image_path: str | os.PathLike[str]) -> str:
    r"""The field's result file name of an image: ``results_<last 3 path parts joined by _>.pkl``.

    Args:
        image_path: the image prefix or a path to one of its files (a ``_color.png``
            suffix is dropped), ``/`` or ``\\`` separated.

    Raises:
        InputError: if ``image_path`` is empty or not a str / path.

    Example:
        >>> result_filename("/data/NOCS/real_test/scene_1/0000")
        'results_real_test_scene_1_0000.pkl'
        >>> result_filename("OUT/train/00000/0003_color.png")
        'results_train_00000_0003.pkl'
    """
    if not isinstance(image_path, (str, os.PathLike)):
        raise InputError(f"image_path must be a str path such as 'real_test/scene_1/0000', got {describe(image_path)}")
    s = os.fspath(image_path).replace("\\", "/")
    if s.endswith("_color.png"):
        s = s[: -len("_color.png")]
    parts = [p for p in s.split("/") if p]
    if not parts:
        raise InputError(f"image_path must name an image such as 'real_test/scene_1/0000', got {image_path!r}")
    return "results_" + "_".join(parts[-3:]) + ".pkl"


def _record_problem(record: Any) -> str | None:
    """What is wrong with a result record, or None if it is well formed."""
    if not isinstance(record, dict):
        return f"must be a dict of result arrays, got {type(record).__name__}"
    for key in REQUIRED_KEYS:
        if key not in record:
            return f"is missing key '{key}'"
    for side in ("gt", "pred"):
        try:
            ids = np.asarray(record[f"{side}_class_ids"])
        except (TypeError, ValueError):
            return f"key '{side}_class_ids' must be an array of ids, got {describe(record[f'{side}_class_ids'])}"
        if ids.ndim != 1:
            return f"key '{side}_class_ids' must be 1D, got shape {ids.shape}"
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            return f"key '{side}_class_ids' must hold integers, got dtype {ids.dtype}"
        n = ids.shape[0]
        for suffix, trailing in _SHAPES.items():
            key = f"{side}_{suffix}"
            if key not in record or suffix == "class_ids":
                continue
            try:
                a = np.asarray(record[key], dtype=np.float64)
            except (TypeError, ValueError):
                return f"key '{key}' must be numeric, got {describe(record[key])}"
            want = (n, *trailing)
            if a.shape != want and not (n == 0 and a.size == 0):
                return f"key '{key}' must have shape {want} for {n} {side} instances, got {a.shape}"
    return None


def write_result(path: str | os.PathLike[str], record: dict[str, Any]) -> None:
    """Write one image's result record as a pickle, atomically.

    The pickle is readable by :func:`read_results`, by the field's evaluation scripts
    and by numpy 1.x (see :func:`~lightproto.data.safe_pickle.dumps_compat`). Values are
    written as given: keep ``*_class_ids`` integer arrays and every RT's last row
    exactly (0, 0, 0, 1), which the official scripts require.

    Args:
        path: the output file, usually ``DIR / result_filename(image_path)``.
        record: the dict of the module docstring's keys.

    Raises:
        InputError: naming the key, if ``record`` lacks a required key or a shape does
            not match its class ids.
        DataError: if the file cannot be written.
    """
    problem = _record_problem(record)
    if problem is not None:
        raise InputError(f"record {problem}")
    try:
        atomic_write_bytes(path, dumps_compat(record))
    except OSError as e:
        raise DataError(f"{path}: cannot write ({e.strerror or e})") from None


def _checked(obj: Any, source: str) -> dict[str, Any]:
    problem = _record_problem(obj)
    if problem is not None:
        raise DataError(f"{source}: result record {problem}")
    return obj


def read_results(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read result records: a ``results_*.pkl``, a folder of them, or a pickle of a list.

    Args:
        path: one per-image pickle (a dict); a folder, whose ``results_*.pkl`` files are
            read in sorted file-name order (the official scripts' order); or one pickle
            holding a list of records (e.g. LaPose's ``pred_result.pkl``).

    Returns:
        The records, dicts exactly as stored (nothing is converted or filled in).

    Raises:
        DataError: naming the file (and the record index and key), if the path is
            missing, a folder has no ``results_*.pkl``, a pickle is unsafe or malformed,
            or a record lacks a required key (:data:`REQUIRED_KEYS`) or has
            inconsistent shapes.
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("results_*.pkl"))
        if not files:
            raise DataError(f"{p}: no results_*.pkl files in this folder")
        records = []
        for f in files:
            obj = safe_load_pickle(f)
            records.append(_checked(obj, str(f)))
        return records
    if not p.exists():
        raise DataError(f"{p}: no such file or folder")
    obj = safe_load_pickle(p)
    if isinstance(obj, (list, tuple)):
        return [_checked(r, f"{p} [record {i}]") for i, r in enumerate(obj)]
    return [_checked(obj, str(p))]


def record_from_sample(sample: NOCSSample, image_id: int | None = None) -> dict[str, Any]:
    """The ground-truth half of a result record from a :class:`~lightproto.data.NOCSSample`.

    Args:
        sample: a sample of :class:`~lightproto.data.NOCSDataset`.
        image_id: stored as ``image_id`` when given.

    Returns:
        A dict with ``gt_class_ids`` (N,) int32 1-based, ``gt_RTs`` (N, 4, 4) float64
        ``[s R | t]``, ``gt_scales`` (N, 3) float64 = ``sample.sizes``,
        ``gt_handle_visibility`` (N,) int32 0/1, ``gt_bboxes`` (N, 4) int32
        (y1, x1, y2, x2) and ``image_path``. Add the ``pred_*`` keys before
        :func:`write_result`.
    """
    rec: dict[str, Any] = {
        "image_path": str(sample.path),
        "gt_class_ids": np.asarray(sample.category_ids, dtype=np.int32) + 1,
        "gt_RTs": sample.sRTs,
        "gt_scales": np.asarray(sample.sizes, dtype=np.float64).reshape(-1, 3).copy(),
        "gt_handle_visibility": np.asarray(sample.handle_visible, dtype=np.int32),
        "gt_bboxes": np.asarray(sample.bboxes, dtype=np.int32).reshape(-1, 4).copy(),
    }
    if image_id is not None:
        rec["image_id"] = int(image_id)
    return rec
