"""Single-model robust PnP: OpenCV USAC (MAGSAC++) and pycolmap LO-RANSAC behind one Protocol.

Both backends share one wrapper (shared/SOLVER_NOTES.md §2.2): the backend's robust
fit, then lightproto's own reprojection residuals, ``lm_rounds`` rounds of
``cv2.solvePnPRefineLM`` on the inliers with re-selection at ``threshold``, and the
gates that raw OpenCV and pycolmap lack: both report 3- and 4-inlier "successes" on
pure outliers and accept collinear object points (SOLVER_NOTES §1.1, §1.2, §4.3), so a
hypothesis needs ``min_inliers`` inliers whose 3D points and pixels both spread in
two directions. Anything else returns ``None``; no OpenCV or pycolmap exception
escapes.

Units: ``points2d`` are full-image pixels (u, v) with integer values at pixel centres
(OpenCV convention), ``points3d`` object coordinates in any unit (normalised
prototype units in lightproto); the translation comes back in the unit of
``points3d``. Thresholds are full-image pixels.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import cv2
import numpy as np
import threadpoolctl
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import threadpool_limits

from .._scoped import SharedSetting
from ..errors import InputError
from ..geometry import _project_camera_points
from ..types import F64, PoseHypothesis
from ..validation import as_K, as_points, as_rotation, check_choice
from ._options import Interval, validate_options

__all__ = [
    "PoseSolver",
    "UsacOptions",
    "ColmapOptions",
    "UsacSolver",
    "ColmapSolver",
    "SOLVERS",
    "get_solver",
    "reprojection_errors",
    "polish_pose",
    "has_3d_spread",
    "has_image_spread",
]

log = logging.getLogger(__name__)


def _limit_blas_to_one() -> Any:
    """Set every loaded BLAS to one thread; returns the function that restores the found limits."""
    cached = getattr(threadpoolctl, "get_cached_controller", None)
    if cached is None:
        limiter = threadpool_limits(limits=1, user_api="blas")
    else:
        limiter = cached().limit(limits=1, user_api="blas")
    return limiter.restore_original_limits


_ONE_BLAS_THREAD = SharedSetting(_limit_blas_to_one)


def one_blas_thread() -> AbstractContextManager[Any]:
    """A context that runs numpy / scipy linear algebra on one BLAS thread, restoring it after.

    The solvers do many small decompositions (SVDs of 2000 x 8 Jacobians, 3 x 3 spreads);
    multi-threaded OpenBLAS makes each of them up to 100x slower on a busy machine
    (measured here: 47 ms against 0.36 ms for a 2003 x 8 SVD).

    The BLAS thread count is process-wide, so the limit is shared by all threads
    (:class:`lightproto._scoped.SharedSetting`): the first context to enter saves the
    caller's limits and sets one thread, and restores exactly the saved limits when it
    exits; concurrent detector calls leave the host's setting as they found it.

    It uses threadpoolctl's own cached list of loaded libraries where threadpoolctl has one
    (``get_cached_controller``; it re-scans when new modules are imported): a fresh scan
    per call cost 0.5-2 ms, which the detector paid several times per instance.
    """
    return _ONE_BLAS_THREAD


_SEED_BOUNDS = Interval(0, 2**31 - 1, integer=True, optional=True)


@runtime_checkable
class PoseSolver(Protocol):
    """What :func:`~lightproto.solvers.extract_instances` needs from a single-model PnP solver.

    A solver holds its options only; ``estimate`` leaves it unchanged, so one solver
    serves every image. The extraction asks :meth:`with_seed` for a freshly seeded copy
    before every proposal, so its proposals are independent yet repeatable.
    """

    @property
    def threshold(self) -> float:
        """Inlier threshold in full-image pixels."""
        ...

    def estimate(self, points2d: ArrayLike, points3d: ArrayLike, K: Any) -> PoseHypothesis | None:
        """One robust pose of (N, 2) pixels against (N, 3) object points, or None."""
        ...

    def residuals(self, points2d: ArrayLike, points3d: ArrayLike, K: Any, hyp: PoseHypothesis) -> F64:
        """(N,) reprojection errors in pixels of the points under ``hyp``."""
        ...

    def with_seed(self, seed: int | None) -> PoseSolver:
        """The same solver with its random generator seeded by ``seed`` (None: nondeterministic).

        It returns a new solver and leaves this one unchanged; a solver without randomness
        may return itself.
        """
        ...


@dataclass(frozen=True)
class UsacOptions:
    """Options of the OpenCV USAC backend (``cv2.solvePnPRansac`` with ``cv2.UsacParams``).

    Score MAGSAC++ (SOLVER_NOTES §1.1, §4.2). USAC's local optimisation is off by
    default: with the wrapper's LM polish (``lm_rounds``) after it, it changed no result
    measurably, and without it ``solvePnPRansac`` is about 8x faster (``lo_iterations``).
    ``lo_iterations=10, lo_sample_size=50`` gives ``flags=cv2.USAC_MAGSAC``'s
    sigma-consensus++; consider it when ``lm_rounds=0``.
    """

    threshold: float = 8.0  # px, full image; SOLVER_NOTES §4.2: 4 -> 8 px gave 6D recall 0.746 -> 0.833
    confidence: float = 0.999  # RANSAC confidence; the paper's value (PAPER_NOTES D.2)
    max_iters: int = 1000  # per call; SOLVER_NOTES §4.2: 400 cost 5 recall points
    seed: int | None = 0  # USAC randomGeneratorState; None = nondeterministic (tests never use None)
    min_inliers: int = 32  # Progressive-X minimum_point_number; rejects USAC's 3-inlier "successes" (§4.3)
    min_spread: float = 0.05  # least sigma2/sigma1 of the inliers' 3D points and pixels; collinear gate (§4.3.5)
    lm_rounds: int = 2  # cv2.solvePnPRefineLM + re-selection rounds; LM still lowers rotation error 15 % (§1.1)
    sampler: str = "uniform"  # "uniform" | "napsac"; NAPSAC: +3-10 recall points, 1.5-3x more FP (§2.4)
    lo_iterations: int = 0  # sigma-consensus++ LO iterations; 0 = no LO (the lm_rounds polish refines anyway).
    #   USAC_MAGSAC's 10 x 50-point LO gave the same recall / FP / errors as 5 x 20 on 120 benchmark images
    #   (0.917 / 0.33 vs 0.912 / 0.33), and 5 x 20 the same as none on 100 (9D recall 0.915 both, FP 0.32 vs
    #   0.33, rotation 0.49 vs 0.51 deg; SynthNOCS val NIoU25 13.8 vs 13.5, 10deg0.5d 9.4 vs 9.5), while LO
    #   was 78 % of the solvePnPRansac time in the detector (8.3 vs 1.0 ms median per call)
    lo_sample_size: int = 20  # points per LO sample when lo_iterations > 0 (USAC_MAGSAC's: 50)

    BOUNDS: ClassVar[dict[str, Interval]] = {
        "threshold": Interval(0.0, None, low_open=True),
        "confidence": Interval(0.0, 1.0, low_open=True, high_open=True),
        "max_iters": Interval(1, None, integer=True),
        "seed": _SEED_BOUNDS,
        "min_inliers": Interval(4, None, integer=True),
        "min_spread": Interval(0.0, 1.0),
        "lm_rounds": Interval(0, 10, integer=True),
        "lo_iterations": Interval(0, 100, integer=True),
        "lo_sample_size": Interval(6, 1000, integer=True),
    }
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"sampler": ("uniform", "napsac")}

    def __post_init__(self) -> None:
        validate_options(self, self.BOUNDS, choices=self.CHOICES)


@dataclass(frozen=True)
class ColmapOptions:
    """Options of the pycolmap backend (``pycolmap.estimate_and_refine_absolute_pose``).

    LO-RANSAC (P3P + EPnP local optimisation) and a Ceres refinement with a Cauchy loss,
    on a PINHOLE camera built from fx, fy, cx, cy (SOLVER_NOTES §1.2).
    """

    threshold: float = 8.0  # px, full image; ransac.max_error; same evidence as UsacOptions.threshold
    confidence: float = 0.999  # ransac.confidence; the paper's value
    max_iters: int = 1000  # ransac.max_num_trials (min_num_trials 0, min_inlier_ratio 0.01, §1.2)
    seed: int | None = 0  # ransac.random_seed; None = nondeterministic (pycolmap's -1)
    min_inliers: int = 32  # as UsacOptions.min_inliers; pycolmap returns 4-inlier models on pure outliers
    min_spread: float = 0.05  # as UsacOptions.min_spread
    lm_rounds: int = 2  # as UsacOptions.lm_rounds: the wrapper is shared (§2.2)
    refine: bool = True  # run pycolmap's Ceres refinement (estimate_and_refine_absolute_pose)
    num_threads: int = 1  # ransac.num_threads; 1 keeps timings comparable with USAC (§1.2)

    BOUNDS: ClassVar[dict[str, Interval]] = {
        "threshold": Interval(0.0, None, low_open=True),
        "confidence": Interval(0.0, 1.0, low_open=True, high_open=True),
        "max_iters": Interval(1, None, integer=True),
        "seed": _SEED_BOUNDS,
        "min_inliers": Interval(4, None, integer=True),
        "min_spread": Interval(0.0, 1.0),
        "lm_rounds": Interval(0, 10, integer=True),
        "num_threads": Interval(1, 256, integer=True),
    }
    FLAGS: ClassVar[tuple[str, ...]] = ("refine",)

    def __post_init__(self) -> None:
        validate_options(self, self.BOUNDS, flags=self.FLAGS)


# ----------------------------------------------------------------------------- helpers


def _errors(points2d: F64, points3d: F64, K: F64, R: F64, t: F64) -> F64:
    """(N,) reprojection errors in px; inf for a point at or behind the camera (Z <= 0): never an inlier."""
    pc = np.einsum("nj,ij->ni", points3d, R) + t  # not BLAS: no thread start-up on a busy machine
    uv, front = _project_camera_points(pc, K)  # K validated by the callers
    err = np.hypot(uv[:, 0] - points2d[:, 0], uv[:, 1] - points2d[:, 1])
    err[~front] = np.inf
    return err


#: Largest accepted coordinate magnitude of ``points2d`` (px) and ``points3d``: far beyond
#: any image or prototype, and small enough that squared distances (k-NN, DBSCAN, the
#: residuals) stay finite in float64. Larger finite values are refused with InputError.
MAX_COORDINATE = 1e8


def _check_pair(points2d: ArrayLike, points3d: ArrayLike) -> tuple[F64, F64]:
    p2 = as_points(points2d, "points2d", 2)
    p3 = as_points(points3d, "points3d", 3)
    if p3.shape[0] != p2.shape[0]:
        raise InputError(f"points3d must have as many rows as points2d ({p2.shape[0]}), got {p3.shape[0]}")
    for name, a in (("points2d", p2), ("points3d", p3)):
        if a.size and np.abs(a).max() > MAX_COORDINATE:
            raise InputError(f"{name} must lie within +-{MAX_COORDINATE:g}, got a value of {np.abs(a).max():.3g}")
    return p2, p3


def _solver_K(K: Any) -> F64:
    """:func:`~lightproto.validation.as_K` for the PnP solvers, which model no skew.

    OpenCV's PnP and pycolmap's pinhole camera have no skew parameter: a skewed K gave
    rotation errors (usac) or silently nothing (colmap), so it is refused as the
    :class:`~lightproto.Detector` refuses it.
    """
    k = as_K(K)
    if k[0, 1] != 0:
        raise InputError(f"K must have zero skew (the PnP solvers model none), got K[0, 1] = {k[0, 1]}")
    return k


def reprojection_errors(
    points2d: ArrayLike, points3d: ArrayLike, K: Any, rotation: ArrayLike, translation: ArrayLike
) -> F64:
    """Pixel distance between each point's projection and its pixel.

    Args:
        points2d: (N, 2) float64, full-image pixels (u, v).
        points3d: (N, 3) float64, object frame.
        K: (3, 3) intrinsics or a Camera.
        rotation: (3, 3) object -> camera.
        translation: (3,) camera frame, unit of ``points3d``.

    Returns:
        (N,) float64 px; ``inf`` for points at or behind the camera (Z <= 0).

    Raises:
        InputError: on badly shaped input.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> reprojection_errors([[345., 243.], [0., 0.]], [[0.1, 0., 0.], [0., 0., -3.]], K, np.eye(3), [0., 0., 2.])
        array([ 3., inf])
    """
    p2, p3 = _check_pair(points2d, points3d)
    R = as_rotation(rotation)
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    return _errors(p2, p3, as_K(K), R, t)


def _spread_ok(x: F64, min_ratio: float) -> bool:
    """sigma2 >= min_ratio * sigma1 > 0 for the singular values of the centred rows."""
    if len(x) < 3:
        return False
    xc = x - x.mean(axis=0)
    ev = np.linalg.eigvalsh(np.einsum("ni,nj->ij", xc, xc))[::-1]  # squared singular values, descending
    return bool(ev[0] > 0 and ev[1] >= (min_ratio**2) * ev[0])


def has_3d_spread(points3d: ArrayLike, min_ratio: float = 0.05) -> bool:
    """Whether 3D points spread in at least two directions (not collinear).

    Planar point sets are fine for PnP; collinear ones leave the rotation about their
    line unobservable, yet raw USAC and pycolmap fit them (SOLVER_NOTES §4.3.5).

    Args:
        points3d: (N, 3) float64.
        min_ratio: least ratio sigma2 / sigma1 of the centred points' singular values.

    Returns:
        True when N >= 3 and sigma2 >= min_ratio * sigma1 > 0.

    Example:
        >>> has_3d_spread([[0., 0., 0.], [1., 0., 0.], [2., 0., 0.]])
        False
        >>> has_3d_spread([[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]])
        True
    """
    return _spread_ok(as_points(points3d, "points3d", 3), min_ratio)


def has_image_spread(points2d: ArrayLike, min_ratio: float = 0.05) -> bool:
    """Whether pixels spread in two directions (a plane seen edge-on does not).

    Args:
        points2d: (N, 2) float64 pixels.
        min_ratio: least ratio sigma2 / sigma1 of the centred pixels' singular values.

    Returns:
        True when N >= 3 and sigma2 >= min_ratio * sigma1 > 0.

    Example:
        >>> has_image_spread([[0., 0.], [5., 5.], [10., 10.]])
        False
    """
    return _spread_ok(as_points(points2d, "points2d", 2), min_ratio)


def _lm(points2d: F64, points3d: F64, K: F64, R: F64, t: F64) -> tuple[F64, F64] | None:
    rvec0 = np.asarray(cv2.Rodrigues(R)[0], dtype=np.float64)
    tvec0 = t.reshape(3, 1).copy()
    try:
        rvec, tvec = cv2.solvePnPRefineLM(points3d, points2d, K, None, rvec0, tvec0)
    except cv2.error as exc:
        log.debug("solvePnPRefineLM failed: %s", str(exc).splitlines()[0])
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    return _rotation(rvec), np.asarray(tvec, dtype=np.float64).reshape(3)


def _rotation(rvec: Any) -> F64:
    """(3, 3) float64 rotation of an OpenCV rotation vector."""
    return np.asarray(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0], dtype=np.float64)


def _polish(
    points2d: F64, points3d: F64, K: F64, R: F64, t: F64, threshold: float, rounds: int, min_inliers: int
) -> tuple[F64, F64, NDArray[np.bool_]] | None:
    inl = _errors(points2d, points3d, K, R, t) < threshold
    for _ in range(rounds):
        if np.count_nonzero(inl) < max(4, min_inliers):
            return None
        fit = _lm(points2d[inl], points3d[inl], K, R, t)
        if fit is None:
            return None
        R, t = fit
        inl = _errors(points2d, points3d, K, R, t) < threshold
    return R, t, inl


def polish_pose(
    points2d: ArrayLike,
    points3d: ArrayLike,
    K: Any,
    rotation: ArrayLike,
    translation: ArrayLike,
    threshold: float = 8.0,
    rounds: int = 2,
    min_inliers: int = 4,
) -> PoseHypothesis | None:
    """Refine a pose by Levenberg-Marquardt on its inliers, re-selecting them each round.

    Each round selects the points with reprojection error below ``threshold`` and runs
    ``cv2.solvePnPRefineLM`` on them from the current pose; the returned inliers are
    re-selected with the final pose.

    Args:
        points2d: (N, 2) float64, full-image pixels (u, v).
        points3d: (N, 3) float64, object frame.
        K: (3, 3) intrinsics or a Camera.
        rotation: (3, 3) initial object -> camera rotation.
        translation: (3,) initial translation, unit of ``points3d``.
        threshold: inlier threshold, px.
        rounds: LM + re-selection rounds (0 only re-selects).
        min_inliers: fewer inliers before a round gives None (at least 4 are used).

    Returns:
        The refined hypothesis (score = number of inliers), or None when too few inliers
        remain or LM fails.

    Example:
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> from lightproto.geometry import project_points
        >>> X = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 3))
        >>> uv = project_points(X, np.eye(3), [0.0, 0.0, 3.0], K)
        >>> hyp = polish_pose(uv, X, K, np.eye(3), [0.01, 0.0, 3.02])
        >>> np.round(hyp.translation, 6) + 0.0, hyp.num_inliers
        (array([0., 0., 3.]), 50)
    """
    p2, p3 = _check_pair(points2d, points3d)
    k = _solver_K(K)
    R = as_rotation(rotation)
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    out = _polish(p2, p3, k, R, t, float(threshold), int(rounds), int(min_inliers))
    if out is None:
        return None
    R, t, inl = out
    return PoseHypothesis(R, t, inl, float(np.count_nonzero(inl)))


# ----------------------------------------------------------------------------- backends


class _WrappedSolver:
    """The wrapper both backends share: checks, backend fit, own residuals, LM, gates."""

    name: ClassVar[str] = ""
    options_class: ClassVar[type] = object
    options: Any

    def __init__(self, options: Any = None) -> None:
        if options is None:
            options = self.options_class()
        if not isinstance(options, self.options_class):
            raise InputError(f"options must be a {self.options_class.__name__}, got {type(options).__name__}")
        self.options = options

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.options!r})"

    @property
    def threshold(self) -> float:
        """Inlier threshold in full-image pixels."""
        return float(self.options.threshold)

    def with_seed(self, seed: int | None) -> Any:
        """The same solver with another seed (:meth:`PoseSolver.with_seed`; per proposal in the extraction)."""
        return type(self)(dataclasses.replace(self.options, seed=seed))

    def residuals(self, points2d: ArrayLike, points3d: ArrayLike, K: Any, hyp: PoseHypothesis) -> F64:
        """(N,) float64 reprojection errors in px of the points under ``hyp``; inf behind the camera."""
        p2, p3 = _check_pair(points2d, points3d)
        return _errors(p2, p3, as_K(K), np.asarray(hyp.rotation, float), np.asarray(hyp.translation, float).reshape(3))

    def _fit(self, points2d: F64, points3d: F64, K: F64) -> tuple[F64, F64] | None:
        """The backend's robust fit: ``(R, t)`` or None; each subclass defines it."""
        raise TypeError(f"{type(self).__name__} must define _fit")

    def estimate(self, points2d: ArrayLike, points3d: ArrayLike, K: Any) -> PoseHypothesis | None:
        """One robust pose of all points, or None (see the class docstring for the gates)."""
        p2, p3 = _check_pair(points2d, points3d)
        k = _solver_K(K)
        o = self.options
        n = p2.shape[0]
        if n < o.min_inliers:
            log.debug("%s: %d points < min_inliers=%d", self.name, n, o.min_inliers)
            return None
        fit = self._fit(p2, p3, k)
        if fit is None:
            return None
        R, t = fit
        out = _polish(p2, p3, k, R, t, o.threshold, o.lm_rounds, o.min_inliers)
        if out is None:
            log.debug("%s: too few inliers to polish", self.name)
            return None
        R, t, inl = out
        count = int(np.count_nonzero(inl))
        if count < o.min_inliers:
            log.debug("%s: %d inliers < min_inliers=%d", self.name, count, o.min_inliers)
            return None
        if not (_spread_ok(p3[inl], o.min_spread) and _spread_ok(p2[inl], o.min_spread)):
            log.debug("%s: degenerate inlier set (collinear 3D points or pixels)", self.name)
            return None
        return PoseHypothesis(R, t, inl, float(count))

    def _seed(self) -> int:
        s = self.options.seed
        return int(np.random.default_rng().integers(2**31 - 1)) if s is None else int(s)


class UsacSolver(_WrappedSolver):
    """OpenCV USAC MAGSAC++ PnP with LM polishing and degeneracy gates.

    Args:
        options: :class:`UsacOptions`; defaults when None.

    Example:
        >>> from lightproto.geometry import project_points
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> X = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
        >>> uv = project_points(X, np.eye(3), [0.0, 0.0, 3.0], K)
        >>> hyp = UsacSolver().estimate(uv, X, K)
        >>> np.round(hyp.translation, 4) + 0.0, hyp.num_inliers
        (array([0., 0., 3.]), 200)
        >>> UsacSolver().estimate(np.zeros((3, 2)), np.zeros((3, 3)), K) is None
        True
    """

    name = "usac"
    options_class = UsacOptions
    options: UsacOptions

    def _fit(self, points2d: F64, points3d: F64, K: F64) -> tuple[F64, F64] | None:
        o = self.options
        p = cv2.UsacParams()
        p.threshold = o.threshold
        p.confidence = o.confidence
        p.maxIterations = o.max_iters
        p.score = cv2.SCORE_METHOD_MAGSAC
        p.loMethod = cv2.LOCAL_OPTIM_SIGMA if o.lo_iterations > 0 else cv2.LOCAL_OPTIM_NULL
        p.loSampleSize = o.lo_sample_size
        p.loIterations = max(1, o.lo_iterations)
        p.sampler = cv2.SAMPLING_NAPSAC if o.sampler == "napsac" else cv2.SAMPLING_UNIFORM
        p.randomGeneratorState = self._seed()
        try:
            ok, _, rvec, tvec, inliers = cv2.solvePnPRansac(points3d, points2d, K.copy(), None, params=p)
        except cv2.error as exc:
            log.debug("usac: solvePnPRansac failed: %s", str(exc).splitlines()[0])
            return None
        if not ok or rvec is None or tvec is None or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            log.debug("usac: no model")
            return None
        return _rotation(rvec), np.asarray(tvec, dtype=np.float64).reshape(3)


class ColmapSolver(_WrappedSolver):
    """pycolmap LO-RANSAC absolute pose (+ Ceres refinement) with the shared LM and gates.

    The camera is ``pycolmap.Camera(model="PINHOLE", params=[fx, fy, cx, cy])`` built from
    ``K``, so COLMAP sees OpenCV's principal point and pixel convention unchanged;
    ``Camera.create_from_model_id`` would put the principal point at (w/2, h/2)
    (SOLVER_NOTES §1.2, §1.4).

    Args:
        options: :class:`ColmapOptions`; defaults when None.

    Example:
        >>> from lightproto.geometry import project_points
        >>> K = np.array([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> X = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
        >>> uv = project_points(X, np.eye(3), [0.0, 0.0, 3.0], K)
        >>> hyp = ColmapSolver().estimate(uv, X, K)
        >>> np.round(hyp.translation, 4) + 0.0, hyp.num_inliers
        (array([0., 0., 3.]), 200)
        >>> ColmapSolver().estimate(np.zeros((3, 2)), np.zeros((3, 3)), K) is None
        True
    """

    name = "colmap"
    options_class = ColmapOptions
    options: ColmapOptions

    def _fit(self, points2d: F64, points3d: F64, K: F64) -> tuple[F64, F64] | None:
        import pycolmap  # imported on first use: it is a few hundred ms to load

        o = self.options
        if K[0, 1] != 0:
            log.debug("colmap: PINHOLE cannot represent skew %g", K[0, 1])
            return None
        width = max(1, math.ceil(max(2.0 * K[0, 2] + 1.0, float(points2d[:, 0].max()) + 1.0)))
        height = max(1, math.ceil(max(2.0 * K[1, 2] + 1.0, float(points2d[:, 1].max()) + 1.0)))
        cam = pycolmap.Camera(model="PINHOLE", width=width, height=height, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = o.threshold
        est.ransac.confidence = o.confidence
        est.ransac.max_num_trials = o.max_iters
        est.ransac.min_num_trials = 0
        est.ransac.min_inlier_ratio = 0.01  # a cap on the trial count, not a success test (§1.2)
        est.ransac.random_seed = self._seed()
        est.ransac.num_threads = o.num_threads
        try:
            if o.refine:
                ans = pycolmap.estimate_and_refine_absolute_pose(points2d, points3d, cam, est)
            else:
                ans = pycolmap.estimate_absolute_pose(points2d, points3d, cam, est)
        except (RuntimeError, ValueError) as exc:
            log.debug("colmap: absolute pose failed: %s", str(exc).splitlines()[0])
            return None
        if ans is None:
            log.debug("colmap: no model")
            return None
        pose = ans["cam_from_world"]
        R = np.asarray(pose.rotation.matrix(), dtype=np.float64)
        t = np.asarray(pose.translation, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            return None
        return R, t


#: Solver name -> class; :func:`get_solver` looks names up here.
SOLVERS: dict[str, type[_WrappedSolver]] = {"usac": UsacSolver, "colmap": ColmapSolver}


def get_solver(name: str = "usac", **options: Any) -> PoseSolver:
    """Build a single-model PnP solver by name.

    Args:
        name: ``"usac"`` (OpenCV MAGSAC++, the default) or ``"colmap"`` (pycolmap).
        **options: fields of :class:`UsacOptions` or :class:`ColmapOptions`, e.g.
            ``threshold=8.0`` (px), ``confidence=0.999``, ``max_iters=1000``, ``seed=0``.

    Returns:
        The solver; it satisfies :class:`PoseSolver`.

    Raises:
        InputError: for an unknown name (listing the valid ones), an unknown option or an
            option out of range.

    Example:
        >>> get_solver("usac", threshold=4.0).threshold
        4.0
        >>> get_solver("ransac")
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: solver must be one of 'colmap', 'usac', got 'ransac'
    """
    check_choice("solver", name, sorted(SOLVERS))
    cls = SOLVERS[name]
    fields = [f.name for f in dataclasses.fields(cls.options_class)]
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise InputError(f"options of solver {name!r} must be among {', '.join(fields)}, got {', '.join(unknown)}")
    return cls(cls.options_class(**options))
