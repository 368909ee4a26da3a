"""The detector: feature backend -> dense matching -> multi-instance 6D -> 9D -> detections.

:class:`Detector` wires a feature backend (:mod:`lightproto.features`), the prototype
bank, dense matching (:mod:`lightproto.matching`) and the solvers
(:mod:`lightproto.solvers`) into one call, ``detector(image, camera) -> list[Detection]``.
:func:`detect` does the same with the shipped default model, loaded once and cached
(the one documented cache of the library: :func:`default_detector`).

Coordinates: the image is resized to the backend's input size and the camera with it;
feature cell centres are mapped back to the caller's pixels, and the solvers run with the
caller's K, so every output is in the caller's image and camera.

Score of a detection: ``coverage * similarity``, where ``coverage`` is the number of
inlier cells divided by the number of feature cells that the detected 3D box covers in
the image (clipped to [0, 1]; occlusion lowers it), and ``similarity`` is the mean cosine
similarity of the inlier matches (clipped to [0, 1]). A whole, well-matched object
scores near 1; a fragment or a weak match low.

JSON schema of :meth:`lightproto.types.Detection.to_dict` (one object per detection)::

    {"category": str, "category_id": int (0-based), "score": float in [0, 1],
     "rotation": 3x3 list (object -> camera), "translation": [x, y, z] metres,
     "translation_normalized": [x, y, z] units of scale, "size": [x, y, z] metres,
     "size_normalized": [x, y, z] (norm 1), "scale": float metres (box diagonal),
     "num_inliers": int, "refined": bool, "box_corners": 8x3 list, camera frame, metres}
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import os
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Sequence, Sized
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from .errors import C_INT_MAX, InputError, ModelError, as_image, as_K, check_range, describe
from .geometry import box_corners, cell_centers, project_camera_points, project_points, transform_points
from .matching import CategoryMatches, MatchOptions, match_features
from .types import F64, Camera, Detection, PoseHypothesis

if TYPE_CHECKING:
    from .solvers import RefineOptions

__all__ = [
    "DetectorOptions", "Detector", "detect", "default_detector", "resolve_camera", "as_camera", "DEFAULT_MODEL",
    "ScaleEstimator", "box_iou", "suppress_across_categories", "MAX_THREADS", "CELL_CACHE_SIZE", "MAX_INPUT_SIDE",
]

log = logging.getLogger(__name__)

#: Path of the shipped default model file.
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "default.pt"

#: Most torch threads :attr:`DetectorOptions.threads` accepts: the machine's CPU count
#: (more intra-op threads than cores only adds contention).
MAX_THREADS: int = max(1, os.cpu_count() or 1)

#: Most cell grids a :class:`Detector` keeps (one per distinct image size, about 100 KB
#: each); the least recently used one is dropped beyond that.
CELL_CACHE_SIZE: int = 32

#: Longest side in pixels of a model file's backend input size (``input_size``); a
#: 4096 x 4096 input already needs gigabytes of activations.
MAX_INPUT_SIDE: int = 4096

#: A scale estimator: ``(category, detection with the mean scale, image) -> scale in metres``.
ScaleEstimator = Callable[[str, Detection, np.ndarray], float]


@dataclass(frozen=True)
class DetectorOptions:
    """Inference options of a :class:`Detector` (defaults come from the model file).

    Attributes:
        fg_threshold: t1 on the foreground maps (paper 0.5).
        similarity_threshold: t2 on the mean-branch similarity (paper 0.7).
        instance_similarity_threshold: t2 of the instance branch.
        pnp_threshold_cells: 6D inlier threshold in feature cells; the pixel threshold is
            this times the cell size in the caller's image (2 cells = 8 px at stride 4,
            SOLVER_NOTES 4.2).
        refine_threshold_cells: 9D inlier threshold in feature cells.
        min_points: least inliers of an instance (Progressive-X's 32).
        max_instances: most instances per category.
        categories: category names to look for (None = all of the model's).
        solver: "usac" or "colmap".
        max_iters: RANSAC iterations per proposal.
        confidence: RANSAC confidence.
        refine: run the 9D refinement (False keeps the mean aspect).
        cross_category_iou: drop a detection whose projected box overlaps a better-scoring
            detection of another category by at least this IoU (one object, one
            category; 0.5 by default); None keeps all, as the paper does (it suppresses only within
            a category).
        seed: seeds every random choice of the solvers.
        threads: torch intra-op threads for the backend, at most :data:`MAX_THREADS` (None =
            leave torch's setting). ``torch.set_num_threads`` is process-wide, so only the
            caller sets it: a model file's ``threads`` default is ignored.

    Integer options are bounded by the C ``int`` the solvers take (2**31 - 1).
    """

    fg_threshold: float = 0.5
    similarity_threshold: float = 0.7
    instance_similarity_threshold: float = 0.7
    pnp_threshold_cells: float = 2.0
    refine_threshold_cells: float = 2.0
    min_points: int = 32
    max_instances: int = 10
    categories: tuple[str, ...] | None = None
    solver: str = "usac"
    max_iters: int = 1000
    confidence: float = 0.999
    refine: bool = True
    cross_category_iou: float | None = 0.5
    seed: int = 0
    threads: int | None = None

    def __post_init__(self) -> None:
        check_range("fg_threshold", self.fg_threshold, 0.0, 1.0)
        check_range("similarity_threshold", self.similarity_threshold, -1.0, 1.0)
        check_range("instance_similarity_threshold", self.instance_similarity_threshold, -1.0, 1.0)
        check_range("pnp_threshold_cells", self.pnp_threshold_cells, 0.0, None, low_open=True)
        check_range("refine_threshold_cells", self.refine_threshold_cells, 0.0, None, low_open=True)
        check_range("min_points", self.min_points, 6, C_INT_MAX, integer=True)
        check_range("max_instances", self.max_instances, 1, C_INT_MAX, integer=True)
        check_range("max_iters", self.max_iters, 1, C_INT_MAX, integer=True)
        check_range("confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)
        check_range("seed", self.seed, 0, 2**31 - 1, integer=True)
        if not isinstance(self.refine, (bool, np.bool_)):
            raise InputError(f"refine must be True or False, got {self.refine!r}")
        if self.cross_category_iou is not None:
            check_range("cross_category_iou", self.cross_category_iou, 0.0, 1.0, low_open=True)
        if self.threads is not None:
            check_range("threads", self.threads, 1, MAX_THREADS, integer=True)
        if self.solver not in ("usac", "colmap"):
            raise InputError(f"solver must be 'usac' or 'colmap', got {self.solver!r}")
        if self.categories is not None:
            if isinstance(self.categories, str) or not all(isinstance(c, str) for c in self.categories):
                raise InputError(f"categories must be a sequence of names, got {self.categories!r}")
            object.__setattr__(self, "categories", tuple(self.categories))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of the options (valid keyword overrides of :meth:`Detector.load`)."""
        return tuple(f.name for f in dataclasses.fields(cls))


def as_camera(camera: Any, width: int, height: int, name: str = "camera") -> Camera:
    """A :class:`Camera` with the image size set, from a Camera or a (3, 3) K."""
    if isinstance(camera, Camera):
        if camera.width is None or camera.height is None:
            return dataclasses.replace(camera, width=int(width), height=int(height))
        if (camera.width, camera.height) != (width, height):
            raise InputError(
                f"{name} is for a {camera.width}x{camera.height} image, got a {width}x{height} image; "
                "use camera.resized(width, height) if the image was resized"
            )
        return camera
    if camera is None:
        raise InputError(f"{name} must be a Camera or a 3x3 K, got None")
    K = as_K(camera, name)
    if K[0, 1] != 0:
        raise InputError(f"{name} must have zero skew, got K[0, 1] = {K[0, 1]}")
    return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height))


def resolve_camera(camera: Any, width: int, height: int, path: str | os.PathLike[str] | None = None) -> Camera:
    """The camera of an image: the given one, else the EXIF focal length of ``path``, else a guess.

    The guess (:func:`lightproto.imageio.guess_camera`, a
    :data:`~lightproto.imageio.DEFAULT_FOV_DEG` field of view) warns once per process.

    Args:
        camera: a :class:`Camera`, a (3, 3) K, or None.
        width: the image width in pixels.
        height: the image height in pixels.
        path: the image file, for its EXIF data.
    """
    from . import imageio

    if camera is not None:
        return as_camera(camera, width, height)
    cam = imageio.camera_from_exif(path) if path is not None else None
    if cam is None:
        _warn_guess(imageio.DEFAULT_FOV_DEG)
        return imageio.guess_camera(width, height)
    return cam if (cam.width, cam.height) == (width, height) else cam.resized(width, height)


class Detector:
    """Category-level detector and 9D pose estimator.

    Build it with :meth:`load` (a model file or ``"default"``) or from parts. Calling it
    is thread-safe on separate images: inference mutates no state.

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
    ) -> None:
        import torch

        from .prototypes import PrototypeBank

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
        if self.options.categories is not None:
            unknown = [c for c in self.options.categories if c not in bank.categories]
            if unknown:
                raise InputError(f"categories must be among {list(bank.categories)}, got unknown {unknown}")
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
            model: ``"default"`` (the shipped model) or a path to a ``.pt`` model file.
            solver: "usac" or "colmap" (default: the model's, normally "usac").
            scale_estimator: optional callable giving the metric scale of a detection;
                the category's mean scale is used otherwise.
            **overrides: any :class:`DetectorOptions` field, e.g. ``similarity_threshold=0.8``,
                ``categories=("mug",)``, ``threads=2``.

        Raises:
            ModelError: if the file is missing or not a lightproto model.
            InputError: on an unknown or out-of-range override.
        """
        from .features import build_backend
        from .modelfile import load_model_file
        from .prototypes import PrototypeBank

        path = DEFAULT_MODEL if str(model) == "default" else Path(model)
        mf = load_model_file(path)
        _check_input_size(mf.backend_config.get("input_size"), path)
        try:
            backend = build_backend(mf.backend_name, mf.backend_config)
            _check_input_size(backend.input_size, path)
            backend.load_state_dict(mf.state_dict, strict=True)  # strict: a missing or extra key raises
        except (InputError, TypeError, ValueError, KeyError) as exc:
            raise ModelError(f"{str(path)!r}: cannot rebuild backend {mf.backend_name!r}: {exc}") from None
        except RuntimeError as exc:
            raise ModelError(f"{str(path)!r}: weights do not fit backend {mf.backend_name!r}: {exc}") from None
        try:
            bank = PrototypeBank.from_state(mf.prototypes)
        except (InputError, ModelError, KeyError, ValueError, TypeError, AttributeError, IndexError) as exc:
            raise ModelError(f"{str(path)!r}: bad prototype bank: {exc}") from None
        known = set(DetectorOptions.field_names())
        bad = sorted(set(overrides) - known)
        if bad:
            raise InputError(f"overrides must be DetectorOptions fields {sorted(known)}, got unknown {bad}")
        defaults = _model_defaults(mf.inference, path)
        unknown = [c for c in defaults.get("categories") or () if c not in bank.categories]
        if unknown and "categories" not in overrides:
            raise ModelError(f"{str(path)!r}: inference categories {unknown} are not among {list(bank.categories)}")
        opts = {**defaults, **overrides}
        if solver is not None:
            opts["solver"] = solver
        if isinstance(opts.get("categories"), list):
            opts["categories"] = tuple(opts["categories"])
        return cls(backend, bank, DetectorOptions(**opts), scale_estimator, meta={"path": str(path), **mf.meta})

    def with_options(self, **changes: Any) -> Detector:
        """A detector sharing this one's backend and prototypes, with some options changed.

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
        matches, _, cell = self.match(rgb, timings)
        return _to_full_pixels(self.solve(matches, cam, cell, rgb, timings), factor)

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
        from ._pipeline import prefetch as pipeline

        check_range("prefetch", prefetch, 0, None, integer=True)
        pairs = _pair_cameras(images, cameras)
        for outcome in pipeline(pairs, lambda pair: self._prepare(*pair), prefetch):
            rgb, cam, factor, matches, cell = outcome.get()
            yield _to_full_pixels(self.solve(matches, cam, cell, rgb), factor)

    def _prepare(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera, int, list[CategoryMatches], float]:
        """The first stage of :meth:`detect_many`: read (reduced), features, matches."""
        rgb, cam, factor = self._read_reduced(image, camera)
        matches, _, cell = self.match(rgb)
        return rgb, cam, factor, matches, cell

    def _read(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera]:
        from . import imageio

        if isinstance(image, (str, os.PathLike)):
            rgb = imageio.read_image(image)
            return rgb, resolve_camera(camera, rgb.shape[1], rgb.shape[0], path=image)
        rgb = as_image(image)
        return rgb, resolve_camera(camera, rgb.shape[1], rgb.shape[0])

    def _read_reduced(self, image: Any, camera: Any) -> tuple[np.ndarray, Camera, int]:
        """:meth:`_read`, decoding a JPEG path at a reduced size where the backend input is much smaller.

        Returns ``(rgb, camera, factor)``: the image decoded at ``1 / factor`` of the
        photo's size (:func:`~lightproto.imageio.read_image_reduced`, never below the
        backend's input size) and the photo's camera (given, or from its EXIF, both for the
        full size) mapped exactly to it.
        """
        from . import imageio

        if not isinstance(image, (str, os.PathLike)):
            rgb, cam = self._read(image, camera)
            return rgb, cam, 1
        H, W = self.backend.input_size
        rgb, factor = imageio.read_image_reduced(image, (W, H))  # features() resizes to (W, H): only shrink
        h, w = rgb.shape[:2]
        cam = resolve_camera(camera, w * factor, h * factor, path=image)
        return rgb, (cam if factor == 1 else cam.resized(w, h)), factor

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

        H, W = self.backend.input_size
        h, w = rgb.shape[:2]
        if (h, w) != (H, W):
            interp = cv2.INTER_AREA if (H < h and W < w) else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (W, H), interpolation=interp)
        if self.options.threads is not None:
            torch.set_num_threads(int(self.options.threads))
        with torch.inference_mode():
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
        mopts = MatchOptions(o.fg_threshold, o.similarity_threshold, o.instance_similarity_threshold)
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
    ) -> list[Detection]:
        """Turn per-category matches into detections (6D extraction, 9D refinement, scores).

        Args:
            matches: per-category matches in the caller's pixels (from :meth:`match`, or
                ground-truth correspondences for an oracle run).
            camera: the caller's camera.
            cell_size: one feature cell in caller pixels (thresholds are in cells).
            image: the RGB image, passed to a scale estimator.
            timings: optional dict receiving ``pose6d`` and ``refine9d`` seconds.
        """
        from .solvers import ExtractOptions, RefineOptions, extract_instances, get_solver

        o = self.options
        K = camera.K
        thr = o.pnp_threshold_cells * cell_size
        solver = get_solver(o.solver, threshold=thr, confidence=o.confidence, max_iters=o.max_iters, seed=o.seed)
        xopts = ExtractOptions(seed=o.seed)
        ropts = RefineOptions(threshold=o.refine_threshold_cells * cell_size, seed=o.seed)
        extracted = []
        t0 = time.perf_counter()
        for m in matches:
            if len(m) >= o.min_points:
                hyps = extract_instances(m.points2d, m.points3d, K, solver, o.min_points, o.max_instances, xopts)
                extracted.append((m, hyps))
        t1 = time.perf_counter()
        if o.refine:  # every instance of every category in one vectorised refinement
            poses = _refined_poses(extracted, K, ropts)
        else:
            poses = [[(h.rotation, h.translation, np.ones(3), False) for h in hyps] for _, hyps in extracted]
        spent = {"pose6d": t1 - t0, "refine9d": time.perf_counter() - t1}
        dets: list[Detection] = []
        for (m, hyps), category_poses in zip(extracted, poses, strict=True):
            dets += self._category_detections(m, hyps, category_poses, camera, cell_size, image)
        dets.sort(key=lambda x: -x.score)
        if o.cross_category_iou is not None and len(dets) > 1:
            boxes = np.stack([_image_box(x, K, camera) for x in dets])
            kept = suppress_across_categories(boxes, [x.category_id for x in dets], o.cross_category_iou)
            dets = [dets[i] for i in kept]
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
        from .solvers import suppress_duplicates

        K = camera.K
        name = self.bank.categories[m.category_id]
        extent = np.asarray(self.bank.extents[m.category_id], dtype=np.float64)
        dets: list[Detection] = []
        centres = []
        for hyp, (R, t, d, refined) in zip(hyps, poses, strict=True):
            size = d * extent
            k = float(np.linalg.norm(size))
            inl_pix = m.points2d[hyp.inliers]
            score = _score(inl_pix, m.scores[hyp.inliers], R, t / k, size / k, K, camera, cell_size)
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
        keep = suppress_duplicates(centres, [x.num_inliers for x in dets]) if dets else []
        return [dets[i] for i in keep]


def _check_input_size(size: Any, path: Path) -> None:
    """Refuse a model file whose backend input is not (H, W) with sides in [1, MAX_INPUT_SIDE]."""
    if size is None:
        return
    try:
        h, w = (int(v) for v in size)  # type: ignore[union-attr]
        ok = 1 <= h <= MAX_INPUT_SIDE and 1 <= w <= MAX_INPUT_SIDE and all(float(v) == int(v) for v in size)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ModelError(
            f"{str(path)!r}: backend input_size must be (H, W) with sides in [1, {MAX_INPUT_SIDE}], got {size!r}"
        )


def _model_defaults(inference: dict[str, Any], path: Path) -> dict[str, Any]:
    """The model file's inference defaults that are DetectorOptions fields, checked on their own.

    ``threads`` is dropped: the torch thread count is process-wide and belongs to the host
    application, never to a file. Bad defaults are the file's fault (ModelError), not the
    caller's.
    """
    known = set(DetectorOptions.field_names()) - {"threads"}
    if "threads" in inference:
        note = "%s: ignoring the model file's threads=%r (only the caller sets torch threads)"
        log.info(note, path, inference["threads"])
    defaults = {k: v for k, v in inference.items() if k in known}
    if isinstance(defaults.get("categories"), list):
        defaults["categories"] = tuple(defaults["categories"])
    try:
        DetectorOptions(**defaults)
    except (InputError, TypeError) as exc:
        raise ModelError(f"{str(path)!r}: bad inference defaults: {exc}") from None
    return defaults


def _to_full_pixels(dets: list[Detection], factor: int) -> list[Detection]:
    """Detections of an image decoded at ``1 / factor`` with their inlier pixels in the full image.

    Poses are camera-frame 3D and need no change; pixel centres map as
    ``u = (u_reduced + 0.5) * factor - 0.5`` (:meth:`~lightproto.types.Camera.resized`).
    """
    if factor == 1:
        return dets
    return [dataclasses.replace(d, inlier_pixels=(d.inlier_pixels + 0.5) * factor - 0.5) for d in dets]


def _refined_poses(
    extracted: Sequence[tuple[CategoryMatches, Sequence[PoseHypothesis]]], K: F64, ropts: RefineOptions
) -> list[list[tuple[F64, F64, F64, bool]]]:
    """``(R, t, deformation, refined)`` of each category's 6D hypotheses after the 9D refinement.

    Each instance is refined on its own points and its category's unclaimed ones
    (``refine_9d`` selects among them by residual). All instances of the image go into one
    vectorised :func:`~lightproto.solvers.refine_9d_many` (the categories' points side by
    side, each instance masked to its own category), so the cost of the refinement hardly
    grows with the number of instances; one with fewer usable points keeps its 6D pose.
    """
    from .solvers import refine_9d_many

    out = [[(h.rotation, h.translation, np.ones(3), False) for h in hyps] for _, hyps in extracted]
    sizes = [len(m) for m, _ in extracted]
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    jobs, masks = [], []
    for c, (m, hyps) in enumerate(extracted):
        claimed = np.zeros(len(m), dtype=np.int64)
        for hyp in hyps:
            claimed += hyp.inliers
        for i, hyp in enumerate(hyps):
            own = ((claimed - hyp.inliers) == 0) & m.instance_valid
            if np.count_nonzero(own) >= ropts.min_points:
                mask = np.zeros(starts[-1], dtype=bool)
                mask[starts[c] : starts[c + 1]] = own
                jobs.append((c, i))
                masks.append(mask)
    if not jobs:
        return out
    hyp_of = [extracted[c][1][i] for c, i in jobs]
    refined = refine_9d_many(
        np.concatenate([m.points2d for m, _ in extracted]),
        np.concatenate([m.points3d_instance for m, _ in extracted]),
        K, [h.rotation for h in hyp_of], [h.translation for h in hyp_of], np.stack(masks), ropts,
    )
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


def _as_boxes(boxes: Any, name: str) -> F64:
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 4:
        raise InputError(f"{name} must be (N, 4) boxes [x0, y0, x1, y1], got shape {b.shape}")
    if not np.isfinite(b).all() or (b[:, 2:] < b[:, :2]).any():
        raise InputError(f"{name} must be finite with x0 <= x1 and y0 <= y1")
    return b


def box_iou(a: F64, b: F64) -> F64:
    """Pairwise IoU of axis-aligned boxes.

    Args:
        a: (N, 4) float64 ``[x0, y0, x1, y1]`` with ``x0 <= x1``, ``y0 <= y1``.
        b: (M, 4) float64, the same.

    Returns:
        (N, M) float64 intersection over union in [0, 1]; 0 where both areas are 0.

    Raises:
        InputError: for another shape, non-finite values or inverted boxes.

    Example:
        >>> box_iou(np.array([[0., 0., 2., 2.]]), np.array([[1., 0., 3., 2.], [5., 5., 6., 6.]]))
        array([[0.33333333, 0.        ]])
    """
    a = _as_boxes(a, "a")
    b = _as_boxes(b, "b")
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=-1)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=-1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def suppress_across_categories(boxes: F64, category_ids: Sequence[int], max_iou: float) -> list[int]:
    """Greedy suppression of detections that overlap a better one of another category.

    Within a category the extraction and :func:`~lightproto.solvers.suppress_duplicates`
    already keep one pose per instance; an object whose pixels matched two categories
    gives one detection in each. This keeps, in the given order (best first), each box
    whose IoU with every kept box of a different category is below ``max_iou``.

    Being 2D, it also drops a real object of another category hidden behind a
    better-scoring one of similar image size; a depth test cannot tell those cases apart
    without metric scales (two categories' mean scales put one object at two depths).

    Args:
        boxes: (N, 4) float64 image boxes ``[u0, v0, u1, v1]``, best detection first.
        category_ids: (N,) their categories.
        max_iou: IoU in (0, 1] from which the worse detection is dropped.

    Returns:
        Indices of the kept detections, in the given order.

    Raises:
        InputError: for boxes that are not (N, 4), or N category ids that do not match.

    Example:
        >>> b = np.array([[0., 0., 10., 10.], [1., 1., 10., 10.], [1., 1., 10., 10.], [20., 0., 30., 9.]])
        >>> suppress_across_categories(b, [0, 0, 1, 2], 0.5)
        [0, 1, 3]
    """
    boxes = _as_boxes(boxes, "boxes")
    cats = np.asarray(category_ids).reshape(-1)
    if len(cats) != len(boxes):
        raise InputError(f"category_ids must have {len(boxes)} entries like boxes, got {len(cats)}")
    check_range("max_iou", max_iou, 0.0, 1.0, low_open=True)
    iou = box_iou(boxes, boxes)
    kept: list[int] = []
    for i in range(len(boxes)):
        if all(cats[j] == cats[i] or iou[i, j] < max_iou for j in kept):
            kept.append(i)
    return kept


def _score(
    inlier_pixels: F64, inlier_scores: F64, R: F64, t: F64, size: F64, K: F64, camera: Camera, cell_size: float
) -> float:
    """Detection score, see the module docstring."""
    if len(inlier_pixels) == 0:
        return 0.0
    corners = project_points(box_corners(size), R, t, K)
    if not np.isfinite(corners).all():
        return 0.0
    hull = cv2.convexHull(corners.astype(np.float32))
    w, h = float(camera.width or 0), float(camera.height or 0)
    frame = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32)
    area, _ = cv2.intersectConvexConvex(hull.reshape(-1, 2), frame)
    cells = max(float(area) / (cell_size * cell_size), 1.0)
    coverage = min(1.0, len(inlier_pixels) / cells)
    similarity = float(np.clip(np.mean(inlier_scores), 0.0, 1.0))
    return float(coverage * similarity)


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


def detect(image: Any, camera: Any = None) -> list[Detection]:
    """Detect objects with the default model and solver (see :class:`Detector`).

    Args:
        image: a path or an (H, W, 3) uint8 RGB array.
        camera: a :class:`Camera` or (3, 3) K; None guesses (with a warning).

    Returns:
        Detections, best score first.
    """
    return default_detector()(image, camera)
