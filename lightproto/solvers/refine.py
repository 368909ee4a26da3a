"""9D refinement: per-axis deformation of the prototype, then the pose with it.

The paper (Fischer, Zhang, Ilg, ICCV 2025, §3.4) refines each 6D detection in two
steps: the deformation ``d`` in R^3 that scales the prototype along its axes
(``d * v``, the prototype's "deformation by scaling along principal axes"), with R, t
fixed; then R, t with the deformed prototype fixed. Both minimise the 2D reprojection
error ``|| pi(K (R (d * v) + t)) - q ||`` over the instance's correspondences.
lightproto solves both with ``scipy.optimize.least_squares`` and a robust loss
(Cauchy, scaled by the threshold) instead of the official code's skimage RANSAC + LM
and ``solvePnPRansac`` (PAPER_NOTES D.3; SOLVER_NOTES §4.2).

**Only the aspect is observable from one image.** ``(k d * v, k t)`` projects exactly
like ``(d * v, t)`` for any k > 0, so the overall scale of ``d`` is fixed: ``d`` is
parametrised as ``exp(B a)`` with ``B`` an orthonormal basis of the plane
``sum(log d) = 0``, i.e. its geometric mean is 1 and two numbers (the aspect) are
estimated. The metric size comes from elsewhere (a category prior or a scale
estimator): ``size = scale * d * extents``.

A weak zero-mean Gaussian prior on ``log d`` (``deformation_prior``, weighted by
``prior_px``) is added to both stages: where an axis is barely observed (a face seen
edge-on), the data alone let depth and aspect drift together (27 % translation errors
with the right rotation); the paper has no such term.

Units: pixels are full-image pixels, translations in the unit of the prototype points.

References:
    T. Fischer, Y. Zhang, E. Ilg. Unified Category-Level Object Detection and Pose
    Estimation from RGB Images using 3D Prototypes. ICCV 2025 (shared/PAPER_NOTES.md D.3).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from ..errors import InputError, as_rotation
from ..types import F64
from ._options import Interval, validate_options
from .pose import _check_pair, _errors, _solver_K, one_blas_thread

__all__ = ["RefineOptions", "Refined9D", "refine_9d"]

log = logging.getLogger(__name__)

#: Orthonormal basis (3, 2) of the log-deformations with zero sum (geometric mean 1).
_ASPECT_BASIS = np.array(
    [
        [1.0 / math.sqrt(2.0), 1.0 / math.sqrt(6.0)],
        [-1.0 / math.sqrt(2.0), 1.0 / math.sqrt(6.0)],
        [0.0, -2.0 / math.sqrt(6.0)],
    ]
)


@dataclass(frozen=True)
class RefineOptions:
    """Options of :func:`refine_9d` (defaults: SOLVER_NOTES §4.2 unless noted)."""

    threshold: float = 8.0  # px; inlier threshold of the result and f_scale of the robust loss (§4.2)
    select_factor: float = 3.0  # use the points whose 6D residual is < 3 x threshold (§4.2)
    max_points: int = 800  # random subsample above this (§4.2: 1000); on 375 extracted instances 800 kept the
    #   recall, raised the median rotation error 0.49 -> 0.54-0.59 deg and cut the time by ~15 %
    min_points: int = 32  # fewer selected points: keep the 6D pose, refined=False (the extraction's label cost)
    loss: str = "cauchy"  # scipy least_squares loss; 9D recall from extracted 6D poses (375 instances of the
    #   benchmark scenes): soft_l1 0.92, cauchy 0.95, arctan 0.95 (SOLVER_NOTES §4.2 used soft_l1)
    joint_aspect: bool = True  # stage 2 refines R, t and the aspect jointly (§4.2); False: R, t only
    max_log_deformation: float = 1.0  # |log d_i| above this (factor e) is implausible: refined=False
    max_nfev: int = 50  # function evaluations per stage (scipy counts the Jacobian's separately)
    tolerance: float = 1e-6  # least_squares ftol = xtol = gtol; scipy's 1e-8 gave the same poses 10 % slower
    seed: int | None = 0  # seeds the subsample; None = nondeterministic
    deformation_prior: float | None = 0.1  # sigma of a zero-mean Gaussian prior on log d_i; None = no prior
    prior_px: float = 0.15  # a one-sigma deformation costs as much as this residual (px) on every point;
    #   0 -> 0.15 raised oracle 9D recall 0.90 -> 0.94 (it removes the depth / deformation drift); 0.4 cost accuracy

    BOUNDS: ClassVar[dict[str, Interval]] = {
        "threshold": Interval(0.0, None, low_open=True),
        "select_factor": Interval(1.0, None),
        "max_points": Interval(8, None, integer=True),
        "min_points": Interval(6, None, integer=True),
        "max_log_deformation": Interval(0.0, None, low_open=True),
        "max_nfev": Interval(1, None, integer=True),
        "tolerance": Interval(0.0, 1.0, low_open=True),
        "seed": Interval(0, 2**31 - 1, integer=True, optional=True),
        "deformation_prior": Interval(0.0, None, low_open=True, optional=True),
        "prior_px": Interval(0.0, None),
    }
    FLAGS: ClassVar[tuple[str, ...]] = ("joint_aspect",)
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"loss": ("linear", "soft_l1", "huber", "cauchy", "arctan")}

    def __post_init__(self) -> None:
        validate_options(self, self.BOUNDS, flags=self.FLAGS, choices=self.CHOICES)


@dataclass(frozen=True, eq=False)
class Refined9D:
    """Result of :func:`refine_9d`.

    Attributes:
        rotation: (3, 3) float64, object -> camera.
        translation: (3,) float64, camera frame, unit of the prototype points.
        deformation: (3,) float64 per-axis factors on the prototype points, geometric mean 1
            (all ones when not refined).
        inliers: (N,) bool mask over the given points: reprojection error of ``d * X`` below
            the threshold under the returned pose.
        refined: False when the 6D pose was kept (too few points, an implausible or
            unobservable deformation, or a failed optimisation).
    """

    rotation: F64
    translation: F64
    deformation: F64
    inliers: NDArray[np.bool_]
    refined: bool

    @property
    def num_inliers(self) -> int:
        """Number of inlier points."""
        return int(np.count_nonzero(self.inliers))


def _project(pc: F64, K: F64) -> F64:
    """(n, 2) pixels of (n, 3) camera points (Z > 0 where called)."""
    z = pc[:, 2]
    return np.column_stack([(K[0, 0] * pc[:, 0] + K[0, 1] * pc[:, 1]) / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]])


def _chain(pc: F64, K: F64, D: F64) -> F64:
    """(2n, p) Jacobian of the pixels given d pc / d params ``D`` (n, 3, p); rows u0, v0, u1, ..."""
    z = pc[:, 2, None]
    x, y = pc[:, 0, None] / z, pc[:, 1, None] / z
    out = np.empty((len(pc), 2, D.shape[2]))
    out[:, 0] = (K[0, 0] * (D[:, 0] - x * D[:, 2]) + K[0, 1] * (D[:, 1] - y * D[:, 2])) / z
    out[:, 1] = K[1, 1] * (D[:, 1] - y * D[:, 2]) / z
    return out.reshape(-1, D.shape[2])


def _tols(o: RefineOptions) -> dict[str, float]:
    return {"ftol": o.tolerance, "xtol": o.tolerance, "gtol": o.tolerance}


def _skew_rows(p: F64) -> F64:
    """(n, 3, 3) cross-product matrices [p]_x."""
    S = np.zeros((len(p), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -p[:, 2], p[:, 1]
    S[:, 1, 0], S[:, 1, 2] = p[:, 2], -p[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -p[:, 1], p[:, 0]
    return S


def _prior_weight(n: int, o: RefineOptions) -> float:
    """Weight of the log-deformation prior residuals: prior_px * sqrt(n) / deformation_prior."""
    if o.deformation_prior is None:
        return 0.0
    return o.prior_px * math.sqrt(n) / o.deformation_prior


def _fit_aspect(q: F64, v: F64, K: F64, R: F64, t: F64, o: RefineOptions) -> F64 | None:
    """Stage 1: aspect coordinates a (2,) with R, t fixed."""
    Bt = _ASPECT_BASIS

    w = _prior_weight(len(q), o)

    RB = R[None, :, :] * Bt.T[:, None, :]  # (2, 3, 3): R diag(B[:, k])

    def fun(a: F64) -> F64:
        pc = (v * np.exp(Bt @ a)) @ R.T + t
        return np.concatenate([(_project(pc, K) - q).ravel(), w * (Bt @ a)])

    def jac(a: F64) -> F64:
        vd = v * np.exp(Bt @ a)
        D = np.stack([vd @ RB[0].T, vd @ RB[1].T], axis=2)  # d pc / d a_k = R (B[:, k] * v * d)
        return np.concatenate([_chain(vd @ R.T + t, K, D), w * Bt])

    r = least_squares(fun, np.zeros(2), jac=jac, loss=o.loss, f_scale=o.threshold, max_nfev=o.max_nfev, **_tols(o))
    if not np.all(np.isfinite(r.x)) or np.linalg.matrix_rank(r.jac) < 2:
        return None
    return np.asarray(r.x, dtype=np.float64)


def _fit_pose(q: F64, v: F64, K: F64, R: F64, t: F64, a: F64, o: RefineOptions) -> tuple[F64, F64, F64] | None:
    """Stage 2: R, t (and the aspect when joint); R = exp([w]_x) R0 with w the rotation increment.

    The Jacobian is that of a left perturbation at the current rotation. It differs from
    the exact one by the invertible left Jacobian of SO(3), so it has the same
    stationary points (the optimum is unchanged; only the steps differ slightly).
    """
    Bt = _ASPECT_BASIS
    joint = o.joint_aspect
    w = _prior_weight(len(q), o)

    def unpack(x: F64) -> tuple[F64, F64, F64]:
        dR = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
        return dR @ R, t + x[3:6], (x[6:8] if joint else a)

    def fun(x: F64) -> F64:
        Rx, tx, ax = unpack(x)
        r = (_project((v * np.exp(Bt @ ax)) @ Rx.T + tx, K) - q).ravel()
        return np.concatenate([r, w * (Bt @ ax)]) if joint else r

    def jac(x: F64) -> F64:
        Rx, tx, ax = unpack(x)
        vd = v * np.exp(Bt @ ax)
        rv = vd @ Rx.T
        D = np.zeros((len(q), 3, 8 if joint else 6))
        D[:, :, :3] = -_skew_rows(rv)  # left perturbation: d (exp([w]x) R v) / d w = -[R v]x
        D[:, 0, 3] = D[:, 1, 4] = D[:, 2, 5] = 1.0
        if joint:
            D[:, :, 6] = vd @ (Rx * Bt[:, 0]).T
            D[:, :, 7] = vd @ (Rx * Bt[:, 1]).T
        Jd = _chain(rv + tx, K, D)
        if not joint:
            return Jd
        prior = np.zeros((3, 8))
        prior[:, 6:8] = w * Bt
        return np.concatenate([Jd, prior])

    x0 = np.concatenate([np.zeros(6), a]) if joint else np.zeros(6)
    r = least_squares(fun, x0, jac=jac, loss=o.loss, f_scale=o.threshold, max_nfev=o.max_nfev, **_tols(o))
    if not np.all(np.isfinite(r.x)) or np.linalg.matrix_rank(r.jac) < len(x0):
        return None
    return unpack(np.asarray(r.x, dtype=np.float64))


def refine_9d(
    points2d: ArrayLike,
    points3d: ArrayLike,
    K: Any,
    rotation: ArrayLike,
    translation: ArrayLike,
    options: RefineOptions | None = None,
) -> Refined9D:
    """Refine a 6D detection to 9D: per-axis deformation, then the pose with it.

    The points used are those whose reprojection error under the given pose is below
    ``select_factor x threshold`` (at most ``max_points`` of them, drawn at random).
    Stage 1 fits the deformation ``d`` with R, t fixed; stage 2 fits R, t (and, with
    ``joint_aspect``, the aspect again) with that deformation as the start.
    **The overall scale of d is not observable from one image and is fixed: d has
    geometric mean 1** (see the module docstring); only the aspect is estimated.

    Args:
        points2d: (N, 2) float64, full-image pixels (u, v) of the instance's
            correspondences (a superset is fine: far points are not selected).
        points3d: (N, 3) float64, prototype points (undeformed, normalised object frame).
        K: (3, 3) full-image intrinsics or a Camera.
        rotation: (3, 3) 6D rotation, object -> camera.
        translation: (3,) 6D translation, unit of ``points3d``.
        options: :class:`RefineOptions`; defaults when None.

    Returns:
        The refined 9D pose. With fewer than ``min_points`` selected points, a failed or
        rank-deficient optimisation, or ``|log d_i| > max_log_deformation``, the 6D pose
        is kept with ``deformation = (1, 1, 1)`` and ``refined = False``; the object is
        never dropped.

    Raises:
        InputError: on badly shaped input, a non-rotation or wrong options.

    Example:
        >>> from lightproto.testing import SceneOptions, make_scene
        >>> s = make_scene(2, SceneOptions(num_instances=(1, 1), shape_deviation=0.15, outlier_ratio=(0.3, 0.3)))
        >>> g = s.instances[0]
        >>> r = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation)
        >>> r.refined, bool(np.abs(np.log(r.deformation / g.deformation)).max() < 0.03)
        (True, True)
        >>> round(float(np.prod(r.deformation)), 9)
        1.0
        >>> refine_9d(s.points2d[:10], s.points3d[:10], s.K, g.rotation, g.translation).refined
        False
    """
    p2, p3 = _check_pair(points2d, points3d)
    k = _solver_K(K)
    R0 = as_rotation(rotation)
    t0 = np.asarray(translation, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(t0)):
        raise InputError(f"translation must be finite, got {t0.tolist()}")
    if options is None:
        options = RefineOptions()
    if not isinstance(options, RefineOptions):
        raise InputError(f"options must be a RefineOptions, got {type(options).__name__}")
    o = options
    res0 = _errors(p2, p3, k, R0, t0)
    kept = Refined9D(R0, t0, np.ones(3), res0 < o.threshold, False)
    sel = np.flatnonzero(res0 < o.select_factor * o.threshold)
    if len(sel) < o.min_points:
        log.debug(
            "refine_9d: %d points within %.1f px < min_points=%d", len(sel), o.select_factor * o.threshold, o.min_points
        )
        return kept
    if len(sel) > o.max_points:
        sel = np.sort(np.random.default_rng(o.seed).choice(sel, size=o.max_points, replace=False))
    q, v = p2[sel], p3[sel]
    with one_blas_thread():
        a = _fit_aspect(q, v, k, R0, t0, o)
        fit = None if a is None else _fit_pose(q, v, k, R0, t0, a, o)
    if a is None:
        log.debug("refine_9d: deformation not observable (rank-deficient Jacobian)")
        return kept
    if fit is None:
        log.debug("refine_9d: pose stage failed (rank-deficient Jacobian)")
        return kept
    R, t, a = fit
    logd = _ASPECT_BASIS @ a
    if np.abs(logd).max() > o.max_log_deformation:
        log.debug("refine_9d: implausible deformation %s", np.round(np.exp(logd), 3).tolist())
        return kept
    d = np.exp(logd)
    inl = _errors(p2, p3 * d, k, R, t) < o.threshold
    return Refined9D(R, t, d, inl, True)
