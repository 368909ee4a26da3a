"""9D refinement: per-axis deformation of the prototype, then the pose with it.

The paper (Fischer, Zhang, Ilg, ICCV 2025, §3.4) refines each 6D detection in two
steps: the deformation ``d`` in R^3 that scales the prototype along its axes
(``d * v``, the prototype's "deformation by scaling along principal axes"), with R, t
fixed; then R, t with the deformed prototype fixed. Both minimise the 2D reprojection
error ``|| pi(K (R (d * v) + t)) - q ||`` over the instance's correspondences.
lightproto solves both by robust Levenberg-Marquardt (the cost of
``scipy.optimize.least_squares`` with a Cauchy loss scaled by the threshold), vectorised
over all instances of an image (:func:`refine_9d_many`), instead of the official code's
skimage RANSAC + LM and ``solvePnPRansac`` (PAPER_NOTES D.3; SOLVER_NOTES §4.2).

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

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..geometry import _project_camera_points, _project_camera_points_jacobian
from ..types import F64
from ..validation import as_finite_array, as_options, as_rotations
from ._options import Interval, validate_options
from .pose import _check_pair, _errors, _solver_K, one_blas_thread

__all__ = ["RefineOptions", "Refined9D", "refine_9d", "refine_9d_many"]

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


def _skew_rows(p: F64) -> F64:
    """(..., 3, 3) cross-product matrices [p]_x of (..., 3) vectors."""
    S = np.zeros((*p.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -p[..., 2], p[..., 1]
    S[..., 1, 0], S[..., 1, 2] = p[..., 2], -p[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -p[..., 1], p[..., 0]
    return S


def _so3_exp(w: F64) -> F64:
    """(M, 3, 3) rotations ``exp([w]_x)`` of (M, 3) rotation vectors (Rodrigues' formula, Taylor near 0)."""
    theta2 = np.einsum("mi,mi->m", w, w)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)  # sin(theta) / theta
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))  # (1 - cos) / theta^2
    W = _skew_rows(w)
    return np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W)


def _rotate(R: F64, p: F64) -> F64:
    """(M, n, 3) points ``R_m p_mn`` of (M, 3, 3) rotations and (M, n, 3) points."""
    return p @ np.swapaxes(R, 1, 2)


def _robust(z: F64, loss: str) -> tuple[F64, F64, F64]:
    """``rho(z)``, ``rho'(z)`` and the curvature weight ``max(rho' + 2 z rho'', eps)`` of scipy's robust losses.

    ``z >= 0`` are squared scaled residuals. The curvature weight is scipy
    ``least_squares``' (its ``scale_for_robust_loss_function``): with it the Gauss-Newton
    matrix is the cost's Hessian up to the residuals' second derivatives, so the
    iterations converge fast near the optimum, where plain reweighting (``rho'``) is
    linear (a factor of about 0.45 per step here).
    """
    if loss == "cauchy":
        d1 = 1.0 / (1.0 + z)
        rho, d2 = np.log1p(z), -d1 * d1
    elif loss == "soft_l1":
        s = np.sqrt(1.0 + z)
        rho, d1, d2 = 2.0 * (s - 1.0), 1.0 / s, -0.5 / (s * s * s)
    elif loss == "huber":
        big = z > 1.0
        root = np.sqrt(np.where(big, z, 1.0))
        rho = np.where(big, 2.0 * root - 1.0, z)
        d1, d2 = np.where(big, 1.0 / root, 1.0), np.where(big, -0.5 / (root * root * root), 0.0)
    elif loss == "arctan":
        d1 = 1.0 / (1.0 + z * z)
        rho, d2 = np.arctan(z), -2.0 * z * d1 * d1
    else:
        rho, d1, d2 = z, np.ones_like(z), np.zeros_like(z)
    return rho, d1, np.maximum(d1 + 2.0 * z * d2, np.finfo(np.float64).eps)


@dataclass(frozen=True, eq=False)
class _Batch:
    """The selected points of M instances, padded to one length n (padded rows are masked out).

    Attributes:
        q: (M, n, 2) pixels.
        v: (M, n, 3) prototype points.
        weight: (M, 2n) 1.0 for the u and v residuals of real points, 0.0 for padding.
        prior: (M,) weight of the log-deformation prior residuals (0 without a prior).
    """

    q: F64
    v: F64
    weight: F64
    prior: F64

    def take(self, idx: NDArray[np.int64]) -> _Batch:
        """The instances ``idx`` (the whole batch when that is all of them)."""
        if len(idx) == len(self.q):
            return self
        return _Batch(self.q[idx], self.v[idx], self.weight[idx], self.prior[idx])


#: A stage's state: arrays with a leading instance axis (M, ...).
_State = tuple[F64, ...]

#: d pc / d parameter of one parameter: three (M, n) arrays or scalars (dX, dY, dZ).
_Derivative = tuple[Any, Any, Any]


def _camera_points(batch: _Batch, R: F64, t: F64, a: F64) -> tuple[F64, F64]:
    """Deformed prototype points ``d * v`` (M, n, 3) and their camera-frame points ``R (d * v) + t``."""
    vd = batch.v * np.exp(a @ _ASPECT_BASIS.T)[:, None, :]
    return vd, _rotate(R, vd) + t[:, None, :]


def _residuals(batch: _Batch, K: F64, pc: F64, a: F64) -> F64:
    """(M, 2n + 3) residuals: the u of every point, then the v, then the three prior terms; padding is 0."""
    M, n = batch.q.shape[:2]
    r = np.empty((M, 2 * n + 3))
    uv = _project_camera_points(pc, K)[0] - batch.q  # NaN behind the camera: such a trial step is rejected
    r[:, :n], r[:, n : 2 * n] = uv[..., 0], uv[..., 1]
    r[:, : 2 * n] *= batch.weight
    r[:, 2 * n :] = batch.prior[:, None] * (a @ _ASPECT_BASIS.T)
    return r


def _jacobian(batch: _Batch, K: F64, pc: F64, derivatives: list[_Derivative]) -> F64:
    """(M, p, 2n + 3) transposed Jacobian of the point residuals; the prior columns are left 0.

    Row j is the pixel derivative of the camera-frame derivative ``derivatives[j]``,
    ``d(u, v) = P d(pc)`` with ``P`` the (2, 3) Jacobian of the pinhole projection
    (:func:`~lightproto.geometry.project_camera_points_jacobian`). Component-major (M, n)
    arrays keep every operation contiguous.
    """
    M, n = batch.q.shape[:2]
    P = _project_camera_points_jacobian(pc, K)  # (M, n, 2, 3); each P[..., i, j] is a contiguous (M, n) view
    rows = [(P[..., i, 0], P[..., i, 1], P[..., i, 2]) for i in range(2)]
    JT = np.zeros((M, len(derivatives), 2 * n + 3))
    for j, d in enumerate(derivatives):
        JT[:, j, :n] = _chain(rows[0], d)
        JT[:, j, n : 2 * n] = _chain(rows[1], d)
    JT[:, :, : 2 * n] *= batch.weight[:, None, :]
    return JT


def _chain(P_row: tuple[F64, F64, F64], d: _Derivative) -> F64 | float:
    """``sum_k P_row[k] * d[k]``: one pixel coordinate's derivative by the chain rule.

    Constant components of ``d`` (the 0.0 and 1.0 of the translation and rotation
    derivatives) cost no array operation; skipping ``P * 0.0`` and ``P * 1.0`` changes no
    bit where ``P`` is finite.
    """
    out: F64 | float = 0.0
    for Pk, dk in zip(P_row, d, strict=True):
        if isinstance(dk, float):
            if dk == 0.0:
                continue
            term = Pk if dk == 1.0 else Pk * dk
        else:
            term = Pk * dk
        out = term if isinstance(out, float) else out + term
    return out


def _aspect_derivatives(R: F64, vd: F64) -> list[_Derivative]:
    """Derivatives ``d pc / d a_k = R (B[:, k] * d * v)`` of the two aspect coordinates."""
    out = []
    for k in range(2):
        d = _rotate(R, vd * _ASPECT_BASIS[:, k])
        out.append((d[..., 0], d[..., 1], d[..., 2]))
    return out


def _aspect_stage(batch: _Batch, K: F64, R: F64, t: F64) -> tuple[Any, Any]:
    """Residual function and retraction of stage 1: aspect coordinates a (M, 2), R, t fixed."""

    def fun(state: _State, idx: NDArray[np.int64]) -> tuple[F64, F64]:
        (a,) = state
        b, Ri = batch.take(idx), R[idx]
        vd, pc = _camera_points(b, Ri, t[idx], a)
        JT = _jacobian(b, K, pc, _aspect_derivatives(Ri, vd))
        JT[:, :, -3:] = b.prior[:, None, None] * _ASPECT_BASIS.T
        return _residuals(b, K, pc, a), JT

    def retract(state: _State, dx: F64) -> _State:
        return (state[0] + dx,)

    return fun, retract


def _pose_stage(batch: _Batch, K: F64, joint: bool) -> tuple[Any, Any]:
    """Residual function and retraction of stage 2: R, t (and the aspect when joint).

    The rotation is updated on the left, ``R <- exp([w]_x) R``, and linearised at the
    current rotation at every step: the Jacobian of a left perturbation,
    ``d (exp([w]_x) R v) / d w = -[R v]_x`` (SOLVER_NOTES §4.2).
    """

    def fun(state: _State, idx: NDArray[np.int64]) -> tuple[F64, F64]:
        R, t, a = state
        b = batch.take(idx)
        vd, pc = _camera_points(b, R, t, a)
        rx, ry, rz = (pc[..., i] - t[:, i, None] for i in range(3))  # R (d * v)
        derivatives: list[_Derivative] = [(0.0, -rz, ry), (rz, 0.0, -rx), (-ry, rx, 0.0)]  # -[R v]_x e_k
        derivatives += [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
        if joint:
            derivatives += _aspect_derivatives(R, vd)
        JT = _jacobian(b, K, pc, derivatives)
        r = _residuals(b, K, pc, a)
        if joint:
            JT[:, 6:8, -3:] = b.prior[:, None, None] * _ASPECT_BASIS.T
        else:
            r[:, -3:] = 0.0  # the aspect is fixed: its prior is a constant, left out
        return r, JT

    def retract(state: _State, dx: F64) -> _State:
        R, t, a = state
        return _so3_exp(dx[:, :3]) @ R, t + dx[:, 3:6], (a + dx[:, 6:8]) if joint else a

    return fun, retract


def _levenberg_marquardt(fun: Any, retract: Any, state: _State, o: RefineOptions) -> tuple[_State, F64, F64]:
    """Robust Levenberg-Marquardt on M independent problems at once.

    Minimises ``0.5 f^2 sum rho((r / f)^2)`` (scipy ``least_squares``' cost with
    ``loss=o.loss``, ``f_scale=o.threshold``) by Gauss-Newton steps on the robust cost
    (gradient ``J^T rho' r``, matrix ``J^T c J`` with the curvature weights ``c`` of
    :func:`_robust`) with Marquardt damping, each instance with its own damping and its own stop
    (relative cost decrease or step below ``o.tolerance``, or ``o.max_nfev`` evaluations).
    The instances share every array operation, so M problems cost little more than one.

    Args:
        fun: ``fun(state_k, idx) -> (r (k, m), JT (k, p, m))``, residuals and transposed Jacobian of
            the instances ``idx`` (k,) at their states ``state_k``.
        retract: ``retract(state, dx (M, p)) -> state``.
        state: the start, arrays with a leading (M,) axis.
        o: the options (loss, threshold, tolerance, max_nfev).

    Returns:
        ``(state, JT_w, cost)``: the solution, the loss-weighted transposed Jacobian
        ``JT sqrt(c)`` (M, p, m) there (scipy's ``result.jac``) (its rank tells observability) and the (M,)
        cost, inf where the start was not finite.
    """
    f2 = o.threshold * o.threshold

    def evaluate(state: _State, idx: NDArray[np.int64]) -> tuple[F64, F64, F64, F64, F64]:
        """Residuals, transposed Jacobian, cost, rho' and the curvature weights of instances ``idx``."""
        r, JT = fun(state, idx)
        with np.errstate(invalid="ignore", over="ignore"):
            rho, d1, curve = _robust(r * r / f2, o.loss)
        return r, JT, 0.5 * f2 * rho.sum(axis=1), d1, curve

    state = tuple(np.array(x) for x in state)
    M = len(state[0])
    r, JT, cost, d1, curve = evaluate(state, np.arange(M))
    p = JT.shape[1]
    active = np.isfinite(cost) & np.isfinite(JT).all(axis=(1, 2))
    cost = np.where(active, cost, np.inf)
    lam = np.full(M, 1e-3)
    travelled = np.zeros((M, p))
    for _ in range(o.max_nfev - 1):
        # Only the instances still iterating are evaluated: a slow one does not make the others pay.
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        JTi = JT[idx]
        A = (JTi * curve[idx, None, :]) @ np.swapaxes(JTi, 1, 2)
        g = ((JTi * d1[idx, None, :]) @ r[idx, :, None])[..., 0]
        diag = np.maximum(np.einsum("mii->mi", A), 1e-12)
        H = A + lam[idx, None, None] * diag[:, :, None] * np.eye(p)
        try:
            dx = -np.linalg.solve(H, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            dx = -(np.linalg.pinv(H) @ g[..., None])[..., 0]
        trial = retract(tuple(x[idx] for x in state), dx)
        r_new, JT_new, cost_new, d1_new, curve_new = evaluate(trial, idx)
        better = np.isfinite(cost_new) & (cost_new < cost[idx]) & np.isfinite(JT_new).all(axis=(1, 2))
        step = np.linalg.norm(dx, axis=1)
        small_step = step < o.tolerance * (o.tolerance + np.linalg.norm(travelled[idx] + dx, axis=1))
        done = better & ((cost[idx] - cost_new < o.tolerance * cost[idx]) | small_step)
        up = idx[better]
        for x, y in zip(state, trial, strict=True):
            x[up] = y[better]
        r[up], JT[up], d1[up], curve[up] = r_new[better], JT_new[better], d1_new[better], curve_new[better]
        cost[up] = cost_new[better]
        travelled[up] += dx[better]
        lam[idx] = np.where(better, np.maximum(lam[idx] / 3.0, 1e-12), lam[idx] * 4.0)
        active[idx] = ~done & ~(~better & (small_step | (lam[idx] > 1e12)))
    return state, JT * np.sqrt(curve)[:, None, :], cost


def _full_rank(JTw: F64, cost: F64) -> NDArray[np.bool_]:
    """(M,) whether each weighted transposed Jacobian (M, p, m) has full rank p and the cost is finite."""
    ok = np.isfinite(cost) & np.isfinite(JTw).all(axis=(1, 2))
    if not ok.any():
        return ok
    rank = np.zeros(len(JTw), dtype=np.int64)
    rank[ok] = np.linalg.matrix_rank(JTw[ok])
    return ok & (rank == JTw.shape[1])


def _batch(p2: F64, p3: F64, rows: list[NDArray[np.int64]], o: RefineOptions) -> _Batch:
    """The selected rows of each instance, padded with copies of its first row (weight 0)."""
    n = max(len(x) for x in rows)
    idx = np.stack([np.concatenate([x, np.full(n - len(x), x[0])]) for x in rows])
    real = (np.arange(n)[None, :] < np.array([len(x) for x in rows])[:, None]).astype(np.float64)
    prior = np.array([_prior_weight(len(x), o) for x in rows])
    return _Batch(p2[idx], p3[idx], np.concatenate([real, real], axis=1), prior)


def _prior_weight(n: int, o: RefineOptions) -> float:
    """Weight of the log-deformation prior residuals: prior_px * sqrt(n) / deformation_prior."""
    if o.deformation_prior is None:
        return 0.0
    return o.prior_px * math.sqrt(n) / o.deformation_prior


def _check_poses(rotations: Any, translations: Any) -> tuple[F64, F64]:
    """(M, 3, 3) rotations and (M, 3) finite translations, validated."""
    R = as_rotations(rotations, "rotations")
    return R, as_finite_array(translations, "translations", (len(R), 3))


def refine_9d_many(
    points2d: ArrayLike,
    points3d: ArrayLike,
    K: Any,
    rotations: ArrayLike,
    translations: ArrayLike,
    masks: ArrayLike | None = None,
    options: RefineOptions | None = None,
) -> list[Refined9D]:
    """:func:`refine_9d` of M instances in one vectorised optimisation.

    Each instance is refined exactly as :func:`refine_9d` would on ``points2d[masks[m]]``
    (the same point selection and subsample, the same cost), but the M least-squares
    problems are solved together: every array operation of the Levenberg-Marquardt
    iterations covers all instances, so the time hardly grows with M.

    Args:
        points2d: (N, 2) float64, full-image pixels (u, v).
        points3d: (N, 3) float64, prototype points (undeformed, normalised object frame).
        K: (3, 3) full-image intrinsics or a Camera.
        rotations: (M, 3, 3) 6D rotations, object -> camera.
        translations: (M, 3) 6D translations, unit of ``points3d``.
        masks: (M, N) bool, the points each instance may use (e.g. its own and the
            unclaimed ones); None lets every instance use all N.
        options: :class:`RefineOptions`; defaults when None.

    Returns:
        M :class:`Refined9D`, in order; each ``inliers`` mask is over all N points and
        False outside the instance's mask.

    Raises:
        InputError: on badly shaped input, a non-rotation or wrong options.

    Example:
        >>> from lightproto.testing import SceneOptions, make_scene
        >>> s = make_scene(2, SceneOptions(num_instances=(2, 2), shape_deviation=0.15))
        >>> Rs = [g.rotation for g in s.instances]
        >>> ts = [g.translation for g in s.instances]
        >>> masks = np.stack([s.labels == i for i in range(2)])  # each instance's own points
        >>> out = refine_9d_many(s.points2d, s.points3d, s.K, Rs, ts, masks)
        >>> [r.refined for r in out], [bool(np.abs(np.log(r.deformation / g.deformation)).max() < 0.05)
        ...                            for r, g in zip(out, s.instances)]
        ([True, True], [True, True])
    """
    p2, p3 = _check_pair(points2d, points3d)
    k = _solver_K(K)
    R0, t0 = _check_poses(rotations, translations)
    o = as_options(options, RefineOptions)
    M, n = len(R0), len(p2)
    if masks is None:
        allowed = np.ones((M, n), dtype=bool)
    else:
        allowed = np.asarray(masks)
        if allowed.dtype != np.bool_ or allowed.shape != (M, n):
            raise InputError(f"masks must be ({M}, {n}) bool, got {allowed.dtype} of shape {allowed.shape}")
    out: list[Refined9D | None] = [None] * M
    rows: list[NDArray[np.int64]] = []
    todo: list[int] = []
    for m in range(M):
        res0 = np.full(n, np.inf)
        own = np.flatnonzero(allowed[m])
        res0[own] = _errors(p2[own], p3[own], k, R0[m], t0[m])
        sel = np.flatnonzero(res0 < o.select_factor * o.threshold)
        out[m] = Refined9D(R0[m], t0[m], np.ones(3), res0 < o.threshold, False)
        if len(sel) < o.min_points:
            log.debug("refine_9d: %d points within %.1f px < min_points=%d", len(sel), o.select_factor * o.threshold,
                      o.min_points)
            continue
        if len(sel) > o.max_points:
            sel = np.sort(np.random.default_rng(o.seed).choice(sel, size=o.max_points, replace=False))
        rows.append(sel)
        todo.append(m)
    if todo:
        with one_blas_thread():
            fitted = _refine_batch(k, R0[todo], t0[todo], _batch(p2, p3, rows, o), o)
        for m, fit in zip(todo, fitted, strict=True):
            if fit is not None:
                R, t, d = fit
                inl = np.zeros(n, dtype=bool)
                own = np.flatnonzero(allowed[m])
                inl[own] = _errors(p2[own], p3[own] * d, k, R, t) < o.threshold
                out[m] = Refined9D(R, t, d, inl, True)
    return [x for x in out if x is not None]


def _refine_batch(K: F64, R0: F64, t0: F64, batch: _Batch, o: RefineOptions) -> list[tuple[F64, F64, F64] | None]:
    """Both stages on a batch; per instance ``(R, t, d)`` or None (unobservable, failed, implausible)."""
    M = len(R0)
    fun, retract = _aspect_stage(batch, K, R0, t0)
    (a,), Jw, cost = _levenberg_marquardt(fun, retract, (np.zeros((M, 2)),), o)
    ok1 = _full_rank(Jw, cost) & np.isfinite(a).all(axis=1)
    a = np.where(ok1[:, None], a, 0.0)
    fun, retract = _pose_stage(batch, K, o.joint_aspect)
    (R, t, a), Jw, cost = _levenberg_marquardt(fun, retract, (R0, t0, a), o)
    ok2 = _full_rank(Jw, cost) & np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1)
    fits: list[tuple[F64, F64, F64] | None] = []
    for m in range(M):
        if not ok1[m]:
            log.debug("refine_9d: deformation not observable (rank-deficient Jacobian)")
            fits.append(None)
            continue
        if not ok2[m]:
            log.debug("refine_9d: pose stage failed (rank-deficient Jacobian)")
            fits.append(None)
            continue
        logd = _ASPECT_BASIS @ a[m]
        if np.abs(logd).max() > o.max_log_deformation:
            log.debug("refine_9d: implausible deformation %s", np.round(np.exp(logd), 3).tolist())
            fits.append(None)
            continue
        fits.append((R[m], t[m], np.exp(logd)))
    return fits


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
    ``joint_aspect``, the aspect again) with that deformation as the start. Both are
    robust Levenberg-Marquardt (the cost of scipy's ``least_squares`` with ``loss`` and
    ``f_scale=threshold``), vectorised over instances in :func:`refine_9d_many`.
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
    t = np.asarray(translation, dtype=np.float64)
    if t.size != 3:
        raise InputError(f"translation must have 3 entries, got shape {t.shape}")
    return refine_9d_many(points2d, points3d, K, [rotation], t.reshape(1, 3), None, options)[0]
