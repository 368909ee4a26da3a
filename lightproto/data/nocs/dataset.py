"""One NOCS-layout image as a :class:`NOCSSample`, and whole splits as a lazy :class:`NOCSDataset`.

:func:`read_sample` reads the files of one image (:mod:`.read`) and joins them: masks
from the instance map, the objects without a label as an ignore region, and the camera
(given, from the dataset's ``camera.json``, or REAL275's / CAMERA25's by the path, see
:mod:`.layout`). :class:`NOCSDataset` lists a split (:func:`~.layout.list_split`) and
reads image ``i`` on ``ds[i]``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import DataError, InputError, describe
from ...types import CATEGORIES, F64, Camera
from ...validation import as_image, as_K
from .layout import (
    BACKGROUND_ID,
    bboxes_from_instance_map,
    camera_for_path,
    list_split,
    prefix_path,
    sample_file,
    srt_matrices,
)
from .read import read_camera_file, read_color, read_depth, read_instance_map, read_label, read_meta, read_nocs

__all__ = ["NOCSSample", "NOCSDataset", "read_sample"]

log = logging.getLogger(__name__)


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
        return srt_matrices(self.scales, self.rotations, self.translations)


# ------------------------------------------------------------------------ camera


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


# ------------------------------------------------------------------------ reading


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
    base = prefix_path(prefix)
    cam = _as_camera(camera)
    label = read_label(sample_file(base, "label"))
    image = read_color(sample_file(base, "color"))
    H, W = image.shape[:2]
    imap = read_instance_map(sample_file(base, "mask"), (H, W))
    meta = read_meta(sample_file(base, "meta"))
    inst = label["instance_ids"]
    masks = imap[None] == inst[:, None, None].astype(np.uint8)
    present = np.unique(imap)
    other = np.setdiff1d(present[present != BACKGROUND_ID].astype(np.int64), inst)
    other_cls = np.array([meta.get(int(i), 0) - 1 for i in other], dtype=np.int64)
    ignore = np.isin(imap, other.astype(np.uint8))
    for i in inst[~masks.any(axis=(1, 2))]:
        log.debug("%s: labelled instance %d has no pixels in the mask", base, int(i))
    bboxes = label["bboxes"] if label["bboxes"] is not None else bboxes_from_instance_map(imap, inst)
    depth = read_depth(sample_file(base, "depth"), (H, W)) if with_depth else None
    nocs = read_nocs(sample_file(base, "coord"), imap) if with_nocs else None
    if cam is None:
        cam = _default_camera(base, W, H)
    else:
        cam = _camera_with_size(cam, W, H, str(sample_file(base, "color")))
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
