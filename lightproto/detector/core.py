"""The detector and its per-image flow: feature backend -> dense matching -> 6D -> 9D -> detections.

:class:`Detector` wires a feature backend (:mod:`lightproto.features`), the prototype
bank, dense matching (:mod:`lightproto.matching`) and the solvers
(:mod:`lightproto.solvers`) into one call, ``detector(image, camera) -> list[Detection]``.
:func:`detect` does the same with the shipped default model, loaded once and cached
(the one documented cache of the library: :func:`default_detector`).

Coordinates: the image is resized to the backend's input size and the camera with it;
feature cell centres are mapped back to the caller's pixels, and the solvers run with the
caller's K, so every output is in the caller's image and camera.

Two-stage mode: :meth:`Detector.detect_in_boxes` poses one instance of a given category in
each 2D box of another detector, and :attr:`DetectorOptions.box_detector` adds the shipped
Open Images SSD's boxes to every image's one-stage detections.

Score of a detection: see :mod:`lightproto.detector.scoring`. Options:
:mod:`lightproto.detector.options`; model files: :mod:`lightproto.detector.model`;
suppression across categories: :mod:`lightproto.solvers.suppress`.

JSON schema of :meth:`lightproto.types.Detection.to_dict` (one object per detection)::

    {"category": str, "category_id": int (0-based), "score": float in [0, 1],
     "rotation": 3x3 list (object -> camera), "translation": [x, y, z] metres,
     "translation_normalized": [x, y, z] units of scale, "size": [x, y, z] metres,
     "size_normalized": [x, y, z] (norm 1), "scale": float metres (box diagonal),
     "num_inliers": int, "refined": bool, "box_corners": 8x3 list, camera frame, metres}
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import logging
import os
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence, Sized
from typing import TYPE_CHECKING, Any

import numpy as np

from .._scoped import SharedSetting
from ..calibration import ScoreCalibration
from ..camera import DEFAULT_FOV_DEG, as_camera, camera_from_exif, guess_camera
from ..errors import InputError, ModelError, describe
from ..geometry import box_corners, cell_centers, project_camera_points, transform_points
from ..io.exif import ExifInfo
from ..io.images import read_photo
from ..matching import CategoryMatches, match_category, match_features
from ..types import F64, Camera, Detection, PoseHypothesis
from ..validation import as_boxes, as_image, check_range
from ..verification import Boxes2DDetections
from .model import load_model
from .options import CATEGORY_LISTS, DetectorOptions
from .scoring import detection_score

if TYPE_CHECKING:
    from ..solvers import RefineOptions

__all__ = ["Detector", "detect", "default_detector", "resolve_camera", "as_camera", "ScaleEstimator", "CELL_CACHE_SIZE"]

log = logging.getLogger(__name__)

#: Most cell grids a :class:`Detector` keeps (one per distinct image size, about 100 KB
#: each); the least recently used one is dropped beyond that.
CELL_CACHE_SIZE: int = 32

#: A scale estimator: ``(category, detection with the mean scale, image) -> scale in metres``.
ScaleEstimator = Callable[[str, Detection, np.ndarray], float]


def resolve_camera(
    camera: Any, width: int, height: int, path: str | os.PathLike[str] | None = None, exif: ExifInfo | None = None
) -> Camera:
    """The camera of an image: the given one, else the EXIF focal length of ``path``, else a guess.

    The guess (:func:`lightproto.camera.guess_camera`, a
    :data:`~lightproto.camera.DEFAULT_FOV_DEG` field of view) warns once per process.

    Args:
        camera: a :class:`Camera`, a (3, 3) K, or None.
        width: the image width in pixels.
        height: the image height in pixels.
        path: the image file, for its EXIF data (read again: prefer ``exif``).
        exif: the EXIF of the image already read (``lightproto.io.read_photo(path).exif``).
    """
    if camera is not None:
        return as_camera(camera, width, height)
    source = exif if exif is not None else path
    cam = camera_from_exif(source) if source is not None else None
    if cam is None:
        _warn_guess(DEFAULT_FOV_DEG)
        return guess_camera(width, height)
    return cam if (cam.width, cam.height) == (width, height) else cam.resized(width, height)


class Detector:
    """Category-level detector and 9D pose estimator.

    Build it with :meth:`load` (a model file or ``"default"``) or from parts. Calling it
    is thread-safe on separate images, and inference leaves no state changed: not the
    detector's (only its cache of cell grids fills), and not the process's. With
    :attr:`DetectorOptions.threads` set, torch's process-wide intra-op thread count is that
    number only while the backend runs, and the caller's count is back after the call
    (:class:`~lightproto._scoped.SharedSetting`: concurrent calls share one change).

    Example:
        >>> det = Detector.load("default")                      # doctest: +SKIP
        >>> dets = det("photo.jpg", Camera.from_fov(4032, 3024, 69.0))  # doctest: +SKIP
    """

    def __init__(
        self,
        backend: Any,
        bank: Any,
        options: DetectorOptions | None = None,
        scale_estimator: ScaleEstimator | None = None,
        meta: dict[str, Any] | None = None,
        score_calibration: ScoreCalibration | None = None,
    ) -> None:
        import torch

        from ..prototypes import PrototypeBank

        if not isinstance(bank, PrototypeBank):
            raise InputError(f"bank must be a PrototypeBank, got {describe(bank)}")
        if bank.feature_dim != backend.feature_dim:
            raise ModelError(
                f"prototype features are {bank.feature_dim}-d but the backend gives {backend.feature_dim}-d"
            )
        self.backend = backend.eval()
        self.bank = bank
        self.options = options or DetectorOptions()
        self.scale_estimator = scale_estimator
        self.meta = dict(meta or {})
        if score_calibration is not None and not isinstance(score_calibration, ScoreCalibration):
            raise InputError(f"score_calibration must be a ScoreCalibration or None, got {describe(score_calibration)}")
        #: Map from raw scores to P(right) (:mod:`lightproto.calibration`), from the model file; None = raw scores.
        self.score_calibration = score_calibration
        for name in CATEGORY_LISTS:
            unknown = [c for c in getattr(self.options, name) or () if c not in bank.categories]
            if unknown:
                raise InputError(f"{name} must be among {list(bank.categories)}, got unknown {unknown}")
        self._vertex_features = torch.from_numpy(np.array(bank.features, dtype=np.float32))
        self._valid = torch.from_numpy(np.array(bank.valid))
        self._vertices = torch.from_numpy(np.array(bank.vertices_padded, dtype=np.float64))
        # LRU cache of cell-centre grids, bounded by CELL_CACHE_SIZE; shared by with_options clones
        self._cells: collections.OrderedDict[tuple[Any, ...], F64] = collections.OrderedDict()
        self._cells_lock = threading.Lock()

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(
        cls,
        model: str | os.PathLike[str] = "default",
        solver: str | None = None,
        scale_estimator: ScaleEstimator | None = None,
        **overrides: Any,
    ) -> Detector:
        """Load a detector from a model file.

        Args:
            model: a shipped model's name (a key of :data:`~lightproto.detector.model.SHIPPED_MODELS`,
                such as ``"default"``) or a path to a ``.pt`` model file.
            solver: "usac" or "colmap" (default: the model's, normally "usac").
            scale_estimator: optional callable giving the metric scale of a detection;
                the category's mean scale is used otherwise.
            **overrides: any :class:`DetectorOptions` keyword (:meth:`DetectorOptions.field_names`),
                nested or flat, e.g. ``similarity_threshold=0.8``, ``min_points=16``,
                ``categories=("mug",)``, ``threads=2``, ``extract=ExtractOptions(max_proposals=12)``.

        Raises:
            ModelError: if the file is missing or not a lightproto model.
            InputError: on an unknown or out-of-range override.
        """
        from ..solvers.instances import import_scipy_in_background

        # The solvers' scipy modules load beside the model and the first image's features
        # (0.3-0.4 s of start-up otherwise spent before the first detection; issue 14).
        import_scipy_in_background()
        parts = load_model(model)
        known = set(DetectorOptions.field_names())
        bad = sorted(set(overrides) - known)
        if bad:
            raise InputError(f"overrides must be DetectorOptions fields {sorted(known)}, got unknown {bad}")
        for name in CATEGORY_LISTS:
            unknown = [c for c in getattr(parts.options, name) or () if c not in parts.bank.categories]
            if unknown and name not in overrides:
                raise ModelError(
                    f"{str(parts.path)!r}: inference {name} {unknown} are not among {list(parts.bank.categories)}"
                )
        opts = dict(overrides)
        if solver is not None:
            opts["solver"] = solver
        options = dataclasses.replace(parts.options, **opts)  # the caller's keywords on top of the file's
        stored = parts.meta.get("score_calibration")
        try:
            calibration = None if stored is None else ScoreCalibration.from_dict(stored)
        except ModelError as exc:
            raise ModelError(f"{str(parts.path)!r}: {exc}") from None
        backend = _channels_last(parts.backend)
        if hasattr(backend, "keep_trunk_map"):  # the shipped SSD goes on from the backend's frozen trunk entries
            from ..features.ssd import SSD_SHARED_ENTRIES_MAX

            backend.keep_trunk_map(min(backend.shareable_trunk_entries(), SSD_SHARED_ENTRIES_MAX))
        if hasattr(backend, "fuse_frozen_entries"):  # after the layout change, which drops fused copies
            backend.fuse_frozen_entries()
        return cls(backend, parts.bank, options, scale_estimator, meta={"path": str(parts.path), **parts.meta},
                   score_calibration=calibration)

    def with_options(self, **changes: Any) -> Detector:
        """A detector sharing this one's backend and prototypes, with some options changed.

        Args:
            **changes: :class:`DetectorOptions` keywords, nested or flat (as for :meth:`load`).

        Example:
            >>> det.with_options(max_instances=1, similarity_threshold=0.8)  # doctest: +SKIP
        """
        bad = sorted(set(changes) - set(DetectorOptions.field_names()))
        if bad:
            raise InputError(f"changes must be DetectorOptions fields, got unknown {bad}")
        clone = Detector.__new__(Detector)
        clone.__dict__.update(self.__dict__)
        clone.options = dataclasses.replace(self.options, **changes)
        return clone

    @property
    def categories(self) -> tuple[str, ...]:
        """The model's category names, in order."""
        return tuple(self.bank.categories)

    # ------------------------------------------------------------------ inference
    def __call__(self, image: Any, camera: Any = None) -> list[Detection]:
        """Detect every instance of the model's categories in one image.

        Args:
            image: a path (PNG, JPEG, ...; EXIF orientation honoured; a JPEG much larger
                than the backend input is decoded at 1/2, 1/4 or 1/8 of its size, see
                :func:`~lightproto.imageio.read_image_reduced`) or an (H, W, 3) uint8 RGB
                array of any size. Outputs are in the full image's pixels either way.
            camera: a :class:`Camera` or a (3, 3) K of that image; None uses the EXIF focal
                length of a path if present, else a field-of-view guess (with a warning).

        Returns:
            Detections, best score first; ``[]`` when nothing is found.
        """
        return self.run(image, camera)

    def run(self, image: Any, camera: Any = None, timings: dict[str, float] | None = None) -> list[Detection]:
        """:meth:`__call__` that also records per-stage wall times.

        Args:
            image: as for :meth:`__call__`.
            camera: as for :meth:`__call__`.
            timings: if given, receives seconds per stage: ``read``, ``features``,
                ``matching``, ``pose6d``, ``refine9d``.
        """
        t0 = time.perf_counter()
        rgb, cam, factor = self._read_reduced(image, camera)
        if timings is not None:
            timings["read"] = time.perf_counter() - t0
        matches, fm, cell = self.match(rgb, timings)
        return _to_full_pixels(self.solve(matches, cam, cell, rgb, timings, feature_maps=fm), factor)

    def detect_many(
        self, images: Iterable[Any], cameras: Any = None, prefetch: int = 1
    ) -> Iterable[list[Detection]]:
        """Detect in many images (a list, a generator of frames, ...), yielding per image.

        With ``prefetch`` > 0 the next images are read and run through the backend (and
        matched) in a background thread while the solvers work on the current one; the
        results are those of calling the detector on each image, in order. An image that
        fails raises its error when its turn comes.

        Args:
            images: iterable of paths or RGB arrays.
            cameras: one camera for all images, an iterable of cameras (one per image), or None.
            prefetch: images prepared ahead (0: one at a time in the caller's thread).

        Raises:
            InputError: if ``cameras`` gives another number of cameras than there are
                images (before any detection when both have a length).
        """
        from .._pipeline import prefetch as pipeline

        check_range("prefetch", prefetch, 0, None, integer=True)
        pairs = _pair_cameras(images, cameras)
        for outcome in pipeline(pairs, lambda pair: self._prepare(*pair), prefetch):
            rgb, cam, factor, matches, fm, cell = outcome.get()
            yield _to_full_pixels(self.solve(matches, cam, cell, rgb, feature_maps=fm), factor)

    def _prepare(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera, int, list[CategoryMatches], Any, float]:
        """The first stage of :meth:`detect_many`: read (reduced), features, matches."""
        rgb, cam, factor = self._read_reduced(image, camera)
        matches, fm, cell = self.match(rgb)
        return rgb, cam, factor, matches, fm, cell

    def detect_in_boxes(
        self,
        image: Any,
        camera: Any,
        boxes: Any,
        categories: Sequence[str],
        scores: Any = None,
    ) -> list[Detection | None]:
        """Pose one instance of a known category inside each 2D box (the two-stage mode).

        Where another detector (a YOLO, a Mask R-CNN, the shipped SSD: :attr:`DetectorOptions.box_detector`)
        already found the objects, this gives each one its 9D pose: the feature cells inside
        the box are matched to the vertices of the box's category only
        (:func:`~lightproto.matching.match_category`), and the extraction, the 9D refinement
        and the score run as for :meth:`__call__` with at most one instance.

        Args:
            image: a path or an (H, W, 3) uint8 RGB array, as for :meth:`__call__`.
            camera: its :class:`Camera` or K (None: as for :meth:`__call__`).
            boxes: (M, 4) float ``(u0, v0, u1, v1)`` in the image's pixels (centre convention).
            categories: M category names, one per box, among :attr:`categories`.
            scores: None, or (M,) box scores in [0, 1] that become the detections' scores (the
                other detector's confidence); None keeps the detector's own score.

        Returns:
            One entry per box, in order: its :class:`Detection`, or None where no pose was
            found (too few matched cells, no model). ``min_score`` and the cross-category
            suppression do not apply: every box is answered.

        Raises:
            InputError: on a bad image or camera, badly shaped or empty boxes, an unknown
                category, or scores out of range.
        """
        box, cats, box_scores = self._check_boxes(boxes, categories, scores)
        rgb, cam, factor = self._read_reduced(image, camera)
        box = (box + 0.5) / factor - 0.5  # the photo's pixels -> those of its reduced decode
        fm = self.features(rgb)
        cell = self.cell_size(rgb.shape[:2])
        found = self._box_detections(fm, rgb, cam, cell, box, cats, box_scores)
        return [None if d is None else _to_full_pixels([d], factor)[0] for d in found]

    def _check_boxes(self, boxes: Any, categories: Any, scores: Any) -> tuple[F64, list[int], F64 | None]:
        """``detect_in_boxes``'s arguments as (M, 4) boxes, category ids and (M,) scores or None."""
        box = as_boxes(boxes, "boxes")
        if np.any(box[:, 2] <= box[:, 0]) or np.any(box[:, 3] <= box[:, 1]):
            raise InputError("boxes must have u1 > u0 and v1 > v0: a box without area holds no cell to pose")
        if isinstance(categories, np.ndarray) and categories.ndim == 1:
            categories = categories.tolist()  # a detector's label array
        if isinstance(categories, str) or not isinstance(categories, Sequence) or len(categories) != len(box):
            raise InputError(f"categories must be a sequence of {len(box)} names, one per box, got {categories!r}")
        unknown = sorted({str(c) for c in categories if c not in self.bank.categories})
        if unknown:
            raise InputError(f"categories must be among {list(self.bank.categories)}, got unknown {unknown}")
        ids = [self.bank.index(c) for c in categories]
        if scores is None:
            return box, ids, None
        s = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(s) != len(box) or not np.all((s >= 0.0) & (s <= 1.0)):
            raise InputError(f"scores must be {len(box)} values in [0, 1], one per box, got {describe(scores)}")
        return box, ids, s

    def _box_detections(
        self, fm: Any, rgb: np.ndarray, camera: Camera, cell: float, boxes: F64, category_ids: Sequence[int],
        scores: F64 | None, posed: Sequence[Detection] = (), reuse_iou: float | None = None,
    ) -> list[Detection | None]:
        """One detection (or None) per box of ``rgb``'s pixels, from feature maps already computed.

        ``posed`` are the image's one-stage detections: a box that one of them of the box's
        category overlaps by ``reuse_iou`` or more (its projected box; None: never) takes
        that detection, re-scored, instead of an extraction of its own (each one-stage
        detection serves one box, the best-overlapping, boxes in order). The two poses are
        of the same object, and the one-stage one had all of the category's matches.
        """
        hc, wc = fm.mean.shape[-2:]
        pixels = self.cell_pixels(rgb.shape[:2], (int(hc), int(wc)))
        solo = self.with_options(max_instances=1, min_score=0.0, cross_category_iou=None, categories=None,
                                 box_detector=None)
        reuse = _reusable(posed, camera, boxes, category_ids, reuse_iou)
        out: list[Detection | None] = []
        for k, (b, c) in enumerate(zip(boxes, category_ids, strict=True)):
            if reuse[k] is not None:
                d = reuse[k]
                out.append(d if scores is None else dataclasses.replace(d, score=float(scores[k])))
                continue
            region = (pixels[..., 0] >= b[0]) & (pixels[..., 0] <= b[2]) & (pixels[..., 1] >= b[1]) & (
                pixels[..., 1] <= b[3]
            )
            m = match_category(
                fm.mean[0], fm.instance[0], None if fm.fg_mean is None else fm.fg_mean[0],
                None if fm.fg_instance is None else fm.fg_instance[0], self._vertex_features, self._valid,
                self._vertices, pixels, c, region, self.options.match,
            )  # fmt: skip
            dets = [] if m is None else solo.solve([m], camera, cell, rgb)
            if not dets:
                out.append(None)
                continue
            out.append(dets[0] if scores is None else dataclasses.replace(dets[0], score=float(scores[k])))
        return out

    def boxes_2d(self, rgb: np.ndarray, feature_maps: Any = None) -> Boxes2DDetections:
        """The 2D detections of :attr:`DetectorOptions.box_detector` on an RGB image.

        Args:
            rgb: (H, W, 3) uint8 RGB image.
            feature_maps: None, or the backend's feature maps of ``rgb``. When they carry a
                :class:`~lightproto.types.TrunkMap` of the SSD's own trunk (the ``mobilenet``
                backends, :meth:`Detector.load`), the SSD goes on from it at the backend's
                input size (:meth:`~lightproto.features.ssd.Oidv4Detector.from_trunk`);
                otherwise it runs on the image at 300x300, as MediaPipe does.

        Returns:
            :class:`~lightproto.verification.Boxes2DDetections` of the model's categories
            (those of :attr:`DetectorOptions.categories` when set) that the 2D detector knows,
            scoring at least :attr:`DetectorOptions.box_min_score`; empty when
            ``box_detector`` is None.
        """
        from ..verification import SSD_CLASSES, ssd_detections

        o = self.options
        wanted = [c for c in (o.categories or self.categories) if SSD_CLASSES.get(c)]
        if o.box_detector is None or not wanted:
            return Boxes2DDetections(np.zeros((0, 4)), (), np.zeros(0))
        from ..features.ssd import shipped_detector

        trunk = getattr(feature_maps, "trunk", None)
        with _torch_threads(o.threads):
            ssd = shipped_detector()
            raw = ssd(rgb) if trunk is None else ssd.from_trunk(trunk, rgb.shape[:2])
        return ssd_detections(raw.boxes, raw.probabilities, wanted, o.box_min_score)

    def _read(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera]:
        if isinstance(image, (str, os.PathLike)):
            photo = read_photo(image)
            rgb = photo.rgb
            return rgb, resolve_camera(camera, rgb.shape[1], rgb.shape[0], exif=photo.exif)
        rgb = as_image(image)
        return rgb, resolve_camera(camera, rgb.shape[1], rgb.shape[0])

    def _read_reduced(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera, int]:
        """:meth:`_read`, decoding a JPEG path at a reduced size where the backend input is much smaller.

        Returns ``(rgb, camera, factor)``: the image decoded at ``1 / factor`` of the
        photo's size (:func:`~lightproto.imageio.read_image_reduced`, never below the
        backend's input size) and the photo's camera (given, or from its EXIF, both for the
        full size) mapped exactly to it.
        """
        if not isinstance(image, (str, os.PathLike)):
            rgb, cam = self._read(image, camera)
            return rgb, cam, 1
        H, W = self.backend.input_size
        photo = read_photo(image, (W, H))  # features() resizes to (W, H): only shrink
        rgb, factor = photo.rgb, photo.factor
        h, w = rgb.shape[:2]
        cam = resolve_camera(camera, w * factor, h * factor, exif=photo.exif)
        return rgb, (cam if factor == 1 else cam.resized(w, h)), factor

    def cell_size(self, image_size: tuple[int, int]) -> float:
        """Side of one feature cell in the pixels of an ``(H, W)`` image (the backend sees it resized).

        Thresholds in cells (:attr:`DetectorOptions.pnp_threshold_cells`, ...) are this many pixels each.
        """
        H, W = self.backend.input_size
        h, w = image_size
        return float(self.backend.stride) * float(np.sqrt((w / W) * (h / H)))

    def cell_pixels(self, image_size: tuple[int, int], grid_shape: tuple[int, int]) -> F64:
        """Centres of the backend's feature cells in the pixels of an ``(H, W)`` image.

        Args:
            image_size: ``(H, W)`` of the caller's image.
            grid_shape: ``(hc, wc)`` cells of the feature maps (``fm.mean.shape[-2:]``).

        Returns:
            (hc, wc, 2) float64 ``(u, v)`` pixel centres, read-only (cached, shared by calls).
        """
        H, W = self.backend.input_size
        h, w = image_size
        return self._cell_pixels(int(grid_shape[0]), int(grid_shape[1]), int(self.backend.stride), w / W, h / H)

    def _cell_pixels(self, h: int, w: int, stride: int, su: float, sv: float) -> F64:
        """Cell centres in caller pixels, from an LRU cache of :data:`CELL_CACHE_SIZE` grids."""
        key = (h, w, stride, su, sv)
        with self._cells_lock:
            cached = self._cells.get(key)
            if cached is not None:
                self._cells.move_to_end(key)
                return cached
        c = cell_centers(h, w, stride)
        cached = np.empty_like(c)
        cached[..., 0] = (c[..., 0] + 0.5) * su - 0.5
        cached[..., 1] = (c[..., 1] + 0.5) * sv - 0.5
        cached.setflags(write=False)
        with self._cells_lock:
            self._cells[key] = cached
            while len(self._cells) > CELL_CACHE_SIZE:
                self._cells.popitem(last=False)
        return cached

    def features(self, rgb: np.ndarray) -> Any:
        """Run the backend on one image resized to its input size; returns FeatureMaps."""
        import torch

        from ..features.base import resize_to_input

        rgb = resize_to_input(rgb, self.backend.input_size)  # the backend's resize, as in training
        with _torch_threads(self.options.threads), torch.inference_mode():
            return self.backend(torch.from_numpy(np.ascontiguousarray(rgb))[None])

    def match(
        self, rgb: np.ndarray, timings: dict[str, float] | None = None
    ) -> tuple[list[CategoryMatches], Any, float]:
        """Features and dense matches of one image.

        Args:
            rgb: (H, W, 3) uint8 RGB image.
            timings: optional dict receiving ``features`` and ``matching`` seconds.

        Returns:
            ``(matches, feature_maps, cell_size)``: per-category matches in the caller's
            pixels, the backend output, and the size of one feature cell in caller pixels.
        """
        t0 = time.perf_counter()
        fm = self.features(rgb)
        t1 = time.perf_counter()
        matches, _, cell = self.match_maps(fm, rgb.shape[:2])
        if timings is not None:
            timings["features"] = t1 - t0
            timings["matching"] = time.perf_counter() - t1
        return matches, fm, cell

    def match_maps(self, fm: Any, image_size: tuple[int, int]) -> tuple[list[CategoryMatches], Any, float]:
        """Dense matches of already computed feature maps of an image of ``(H, W)`` pixels (see :meth:`match`)."""
        H, W = self.backend.input_size
        h, w = image_size
        su, sv = w / W, h / H
        hc, wc = fm.mean.shape[-2:]
        pixels = self._cell_pixels(int(hc), int(wc), int(fm.stride), su, sv)
        o = self.options
        mopts = o.match
        wanted = None if o.categories is None else [self.bank.index(c) for c in o.categories]
        matches = match_features(
            fm.mean[0],
            fm.instance[0],
            None if fm.fg_mean is None else fm.fg_mean[0],
            None if fm.fg_instance is None else fm.fg_instance[0],
            self._vertex_features,
            self._valid,
            self._vertices,
            pixels,
            mopts,
            wanted,
        )
        return matches, fm, float(fm.stride) * float(np.sqrt(su * sv))

    def solve(
        self,
        matches: Sequence[CategoryMatches],
        camera: Camera,
        cell_size: float,
        image: np.ndarray | None = None,
        timings: dict[str, float] | None = None,
        feature_maps: Any = None,
    ) -> list[Detection]:
        """Turn per-category matches into detections (6D extraction, 9D refinement, scores).

        Args:
            matches: per-category matches in the caller's pixels (from :meth:`match`, or
                ground-truth correspondences for an oracle run).
            camera: the caller's camera.
            cell_size: one feature cell in caller pixels (thresholds are in cells).
            image: the RGB image, passed to a scale estimator.
            timings: optional dict receiving ``pose6d`` and ``refine9d`` seconds (and
                ``boxes2d`` with a :attr:`DetectorOptions.box_detector`).
            feature_maps: the image's feature maps (from :meth:`match`); with ``image``
                and a :attr:`DetectorOptions.box_detector` they pose that detector's boxes too.
        """
        from ..solvers import extract_instances, suppress_overlapping_boxes_2d

        o = self.options
        K = camera.K
        solver = o.build_solver(cell_size)
        xopts = o.extract_options()
        ropts = o.refine_options(cell_size)
        extracted = []
        t0 = time.perf_counter()
        for m in matches:
            if len(m) >= o.min_points:
                hyps = extract_instances(m.points2d, m.points3d, K, solver, o.min_points, o.max_instances, xopts)
                extracted.append((m, hyps))
        t1 = time.perf_counter()
        if ropts is not None:  # every instance of every category in one vectorised refinement
            refined_ids = None if o.refine_categories is None else {self.bank.index(c) for c in o.refine_categories}
            fixed_ids = {self.bank.index(c) for c in o.refine_fixed_aspect or ()}
            poses = _refined_poses(extracted, K, ropts, o.refine_points, refined_ids, fixed_ids)
        else:
            poses = [[(h.rotation, h.translation, np.ones(3), False) for h in hyps] for _, hyps in extracted]
        spent = {"pose6d": t1 - t0, "refine9d": time.perf_counter() - t1}
        dets: list[Detection] = []
        for (m, hyps), category_poses in zip(extracted, poses, strict=True):
            dets += self._category_detections(m, hyps, category_poses, camera, cell_size, image)
        dets.sort(key=lambda x: -x.score)
        if o.cross_category_iou is not None and len(dets) > 1:
            boxes = detection_boxes_2d(dets, camera)
            kept = suppress_overlapping_boxes_2d(boxes, [x.category_id for x in dets], o.cross_category_iou)
            dets = [dets[i] for i in kept]
        if o.box_detector is not None and feature_maps is not None and image is not None:
            t2 = time.perf_counter()
            found = self.boxes_2d(image, feature_maps)
            ids = [self.bank.index(c) for c in found.categories]
            seeded = self._box_detections(feature_maps, image, camera, cell_size, found.boxes, ids, found.scores,
                                          posed=dets, reuse_iou=o.cross_category_iou)
            dets = _with_seeded([d for d in seeded if d is not None], dets, camera, o.cross_category_iou)
            spent["boxes2d"] = time.perf_counter() - t2
        if o.min_score > 0.0:
            dets = [x for x in dets if x.score >= o.min_score]
        if timings is not None:
            timings.update(spent)
        return dets

    def _category_detections(
        self,
        m: CategoryMatches,
        hyps: Sequence[PoseHypothesis],
        poses: Sequence[tuple[F64, F64, F64, bool]],
        camera: Camera,
        cell_size: float,
        image: np.ndarray | None,
    ) -> list[Detection]:
        """Detections of one category from its 6D hypotheses and their 9D poses: scores, duplicate removal."""
        from ..solvers import suppress_duplicate_translations

        K = camera.K
        name = self.bank.categories[m.category_id]
        extent = np.asarray(self.bank.extents[m.category_id], dtype=np.float64)
        dets: list[Detection] = []
        centres = []
        for hyp, (R, t, d, refined) in zip(hyps, poses, strict=True):
            size = d * extent
            k = float(np.linalg.norm(size))
            inl_pix = m.points2d[hyp.inliers]
            score = detection_score(inl_pix, m.scores[hyp.inliers], R, t / k, size / k, K, camera, cell_size)
            if self.score_calibration is not None and self.options.calibrated_scores:
                score = self.score_calibration.probability(score, len(inl_pix), name)
            det = Detection(
                category=name,
                category_id=int(m.category_id),
                score=score,
                rotation=R,
                translation_normalized=t / k,
                size_normalized=size / k,
                scale=float(self.bank.mean_scales[m.category_id]),
                inlier_pixels=inl_pix,
                refined=refined,
            )
            if self.scale_estimator is not None and image is not None:
                s = float(self.scale_estimator(name, det, image))
                if not (np.isfinite(s) and s > 0):
                    raise InputError(f"scale_estimator must return a positive finite scale, got {s}")
                det = dataclasses.replace(det, scale=s)
            dets.append(det)
            centres.append(t)
        # Two 6D models of one instance can converge to the same 9D pose: keep the better one.
        keep = suppress_duplicate_translations(centres, [x.num_inliers for x in dets]) if dets else []
        return [dets[i] for i in keep]


def _reusable(
    posed: Sequence[Detection], camera: Camera, boxes: F64, category_ids: Sequence[int], iou: float | None
) -> list[Detection | None]:
    """For each box, the one-stage detection of its category that overlaps it by ``iou`` or more, or None.

    Boxes are served in order; each detection goes to one box at most, the box's best
    unused match by projected-box IoU.
    """
    found: list[Detection | None] = [None] * len(boxes)
    if not posed or iou is None or len(boxes) == 0:
        return found
    from ..solvers import box_iou_2d

    overlap = box_iou_2d(boxes, detection_boxes_2d(posed, camera))
    same = np.asarray(category_ids)[:, None] == np.array([d.category_id for d in posed])[None, :]
    overlap = np.where(same & (overlap >= iou), overlap, -1.0)
    for k in range(len(boxes)):
        j = int(np.argmax(overlap[k]))
        if overlap[k, j] >= 0.0:
            found[k] = posed[j]
            overlap[:, j] = -1.0
    return found


def _with_seeded(
    seeded: list[Detection], dets: list[Detection], camera: Camera, iou: float | None
) -> list[Detection]:
    """Box-seeded detections and the one-stage ones that none of them overlaps, best score first.

    A 2D detector trained on real photos decides the category where it found an object: a
    one-stage detection whose projected box overlaps a seeded one's by ``iou`` or more is
    the same object, whatever its category, and is dropped (None: all are kept).
    """
    if seeded and dets and iou is not None:
        from ..solvers import box_iou_2d

        overlap = box_iou_2d(detection_boxes_2d(dets, camera), detection_boxes_2d(seeded, camera))
        dets = [d for d, row in zip(dets, overlap, strict=True) if not np.any(row >= iou)]
    return sorted([*seeded, *dets], key=lambda x: -x.score)


def _channels_last(module: Any) -> Any:
    """``module`` with its convolution weights in channels-last (NHWC) layout, in place.

    torch's CPU convolutions (oneDNN) run faster on it, and the activations after the
    first convolution stay channels-last. On the 2-core AMD machine of issue 14 the
    detector's feature stage took 34.5 ms instead of 39.0 with the ``mobilenet`` default and
    17.3 instead of 18.3 with ``conv`` (medians over 48 SynthNOCS images, interleaved; the
    image tensor, a permuted HWC array, was channels-last already). The values are those of
    the NCHW layout up to float rounding; 2D weights (linear layers) are left as they are.
    """
    import torch

    return module.to(memory_format=torch.channels_last)


def _to_full_pixels(dets: list[Detection], factor: int) -> list[Detection]:
    """Detections of an image decoded at ``1 / factor`` with their inlier pixels in the full image.

    Poses are camera-frame 3D and need no change; pixel centres map as
    ``u = (u_reduced + 0.5) * factor - 0.5`` (:meth:`~lightproto.types.Camera.resized`).
    """
    if factor == 1:
        return dets
    return [dataclasses.replace(d, inlier_pixels=(d.inlier_pixels + 0.5) * factor - 0.5) for d in dets]


def _refined_poses(
    extracted: Sequence[tuple[CategoryMatches, Sequence[PoseHypothesis]]],
    K: F64,
    ropts: RefineOptions,
    points: str = "instance",
    category_ids: set[int] | None = None,
    fixed_aspect_ids: set[int] | None = None,
) -> list[list[tuple[F64, F64, F64, bool]]]:
    """``(R, t, deformation, refined)`` of each category's 6D hypotheses after the 9D refinement.

    Each instance is refined on its own points and its category's unclaimed ones
    (``refine_9d`` selects among them by residual): the instance branch's valid matches
    there (``points="instance"``) or all of the mean branch's (``"mean"``,
    :attr:`DetectorOptions.refine_points`). Categories outside ``category_ids`` (None: all)
    keep their 6D poses; those in ``fixed_aspect_ids`` are refined with ``joint_aspect``
    off (:attr:`DetectorOptions.refine_fixed_aspect`). The instances of the image go into one
    vectorised :func:`~lightproto.solvers.refine_9d_many` per kind of second stage (the
    categories' points side by side, each instance masked to its own category), so the cost
    of the refinement hardly grows with the number of instances; one with fewer usable
    points keeps its 6D pose.
    """
    from ..solvers import refine_9d_many

    out = [[(h.rotation, h.translation, np.ones(3), False) for h in hyps] for _, hyps in extracted]
    sizes = [len(m) for m, _ in extracted]
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    jobs, masks = [], []
    for c, (m, hyps) in enumerate(extracted):
        if category_ids is not None and m.category_id not in category_ids:
            continue
        claimed = np.zeros(len(m), dtype=np.int64)
        for hyp in hyps:
            claimed += hyp.inliers
        for i, hyp in enumerate(hyps):
            own = (claimed - hyp.inliers) == 0
            if points == "instance":
                own &= m.instance_valid
            if np.count_nonzero(own) >= ropts.min_points:
                mask = np.zeros(starts[-1], dtype=bool)
                mask[starts[c] : starts[c + 1]] = own
                jobs.append((c, i))
                masks.append(mask)
    if not jobs:
        return out
    p2 = np.concatenate([m.points2d for m, _ in extracted])
    p3 = np.concatenate([m.points3d_instance if points == "instance" else m.points3d for m, _ in extracted])
    fixed = np.array([extracted[c][0].category_id in (fixed_aspect_ids or ()) for c, _ in jobs], dtype=bool)
    refined: list[Any] = [None] * len(jobs)
    # One vectorised call per kind of second stage: joint (the options') and R, t only.
    for group, group_opts in ((~fixed, ropts), (fixed, dataclasses.replace(ropts, joint_aspect=False))):
        idx = np.flatnonzero(group)
        if len(idx) == 0:
            continue
        hyps = [extracted[jobs[k][0]][1][jobs[k][1]] for k in idx]
        results = refine_9d_many(p2, p3, K, [h.rotation for h in hyps], [h.translation for h in hyps],
                                 np.stack([masks[k] for k in idx]), group_opts)
        for k, r9 in zip(idx, results, strict=True):
            refined[k] = r9
    for (c, i), r9 in zip(jobs, refined, strict=True):
        out[c][i] = (r9.rotation, r9.translation, r9.deformation, r9.refined)
    return out


def _image_box(det: Detection, K: F64, camera: Camera) -> F64:
    """(4,) float64 ``[u0, v0, u1, v1]``: bounds of the projected 3D box, in caller pixels.

    Only corners in front of the camera (Z > 1e-6 in the normalised frame) are projected;
    a box wholly behind it gives a zero-area box (IoU 0 with everything). The bounds are
    clipped to the image when the camera knows its size.
    """
    corners = transform_points(box_corners(det.size_normalized), det.rotation, det.translation_normalized)
    uv, front = project_camera_points(corners, K, min_depth=1e-6)
    if not front.any():
        return np.zeros(4)
    lo, hi = uv[front].min(axis=0), uv[front].max(axis=0)
    if camera.width is not None and camera.height is not None:
        top = np.array([camera.width - 0.5, camera.height - 0.5])
        lo, hi = np.clip(lo, -0.5, top), np.clip(hi, -0.5, top)
    return np.concatenate([lo, hi])


def detection_boxes_2d(detections: Sequence[Detection], camera: Camera) -> F64:
    """(M, 4) float64 ``[u0, v0, u1, v1]``: each detection's projected 3D box bounds (``_image_box``).

    Args:
        detections: M detections of one image.
        camera: the image's camera (its size clips the bounds).

    Returns:
        (M, 4) float64, caller pixels, centre convention; (0, 4) for no detections.
    """
    if not detections:
        return np.zeros((0, 4))
    return np.stack([_image_box(d, camera.K, camera) for d in detections])


def _is_k_like(x: Any) -> bool:
    try:
        return np.asarray(x, dtype=float).shape == (3, 3)
    except (TypeError, ValueError):
        return False


def _pair_cameras(images: Iterable[Any], cameras: Any) -> Iterable[tuple[Any, Any]]:
    """``(image, camera)`` pairs of :meth:`Detector.detect_many`; a camera count that differs is an error."""
    if cameras is None or isinstance(cameras, (Camera, np.ndarray)) or _is_k_like(cameras):
        for img in images:
            yield img, cameras
        return
    if isinstance(images, Sized) and isinstance(cameras, Sized) and len(images) != len(cameras):
        raise InputError(f"cameras must have one camera per image ({len(images)}), got {len(cameras)}")
    cams = iter(cameras)
    end = object()
    for i, img in enumerate(images):
        cam = next(cams, end)
        if cam is end:
            raise InputError(f"cameras must have one camera per image, got {i} cameras for more than {i} images")
        yield img, cam


_warned_guess = threading.Event()


def _warn_guess(fov: float) -> None:
    if not _warned_guess.is_set():
        _warned_guess.set()
        warnings.warn(
            f"no camera given and no EXIF focal length found: assuming a {fov:.0f} deg horizontal field of view; "
            "pass camera=Camera(...) for metric results",
            stacklevel=4,
        )


@functools.lru_cache(maxsize=1)
def default_detector() -> Detector:
    """The shipped default detector, loaded on first use and cached for the process.

    This is the library's only cache. ``default_detector.cache_clear()`` drops it.
    """
    return Detector.load("default")


def detect(image: Any, camera: Any = None, **overrides: Any) -> list[Detection]:
    """Detect objects with the default model and solver (see :class:`Detector`).

    Args:
        image: a path or an (H, W, 3) uint8 RGB array.
        camera: a :class:`Camera` or (3, 3) K; None guesses (with a warning).
        **overrides: :class:`DetectorOptions` keywords for this call, e.g. ``min_points=16``
            (:meth:`Detector.with_options`: the cached model is shared, not reloaded).

    Returns:
        Detections, best score first.
    """
    det = default_detector()
    return (det.with_options(**overrides) if overrides else det)(image, camera)


def _set_torch_threads() -> Callable[[], object]:
    """Set torch's intra-op threads to this thread's wanted count; returns the restore of the found count."""
    import torch

    found = torch.get_num_threads()
    torch.set_num_threads(_wanted_threads.count)
    return lambda: torch.set_num_threads(found)


_wanted_threads = threading.local()
_TORCH_THREADS = SharedSetting(_set_torch_threads)


@contextlib.contextmanager
def _torch_threads(count: int | None) -> Iterator[None]:
    """Run the block with ``count`` torch intra-op threads (None: unchanged), restoring the caller's after.

    ``torch.set_num_threads`` is process-wide, so the change is shared by concurrent calls
    (:class:`~lightproto._scoped.SharedSetting`): the first call to enter sets its count
    and restores the caller's when it leaves; calls that enter meanwhile run with the count
    in force.
    """
    if count is None:
        yield
        return
    _wanted_threads.count = int(count)
    with _TORCH_THREADS:
        yield
