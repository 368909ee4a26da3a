"""9D refinement: known deformations, the fixed overall scale, fallbacks, Jacobians, errors."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import project_camera_points, rotation_angle_deg
from lightproto.solvers import Refined9D, RefineOptions, get_solver, refine_9d, refine_9d_many
from lightproto.solvers.refine import (
    _ASPECT_BASIS,
    _aspect_stage,
    _Batch,
    _levenberg_marquardt,
    _pose_stage,
    _robust,
    _rotate,
    _so3_exp,
)
from lightproto.testing import SceneOptions, make_scene

EXACT = RefineOptions(deformation_prior=None)


def _scene(seed=4, dev=0.12, **kw):
    opts = SceneOptions(num_instances=(1, 1), shape_deviation=dev, noise_px=(0.0, 0.0), quantize=False, **kw)
    return make_scene(seed, opts)


def test_refine_recovers_deformation_noise_free():
    s = _scene(outlier_ratio=(0.0, 0.0), wrong_fraction=(0.0, 0.0), flip_probability=0.0)
    g = s.instances[0]
    # start from a 2-degree, 1 %-off pose: stage 1 sees a biased pose, stage 2 fixes both
    import cv2

    R0 = cv2.Rodrigues(np.array([[0.02], [-0.02], [0.01]]))[0] @ g.rotation
    r = refine_9d(s.points2d, s.points3d, s.K, R0, g.translation * 1.01, EXACT)
    assert r.refined
    np.testing.assert_allclose(r.deformation, g.deformation, rtol=1e-4)
    assert rotation_angle_deg(r.rotation, g.rotation) < 1e-3
    np.testing.assert_allclose(r.translation, g.translation, rtol=1e-5)
    assert r.inliers.all()


def test_refine_is_robust_to_outliers_and_flips():
    s = make_scene(6, SceneOptions(num_instances=(1, 1), shape_deviation=0.12, outlier_ratio=(0.5, 0.5)))
    g = s.instances[0]
    r = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation)
    assert r.refined
    assert np.abs(np.log(r.deformation / g.deformation)).max() < 0.03
    assert rotation_angle_deg(r.rotation, g.rotation) < 1.0
    # the inlier mask is over the given rows and mostly true matches
    assert r.inliers.shape == (len(s),) and np.mean(s.labels[r.inliers] == 0) > 0.9


def test_refine_keeps_overall_scale_fixed():
    # (k d X, k t) projects like (d X, t): only the aspect is observable, d has geometric mean 1
    s = _scene(seed=8, outlier_ratio=(0.0, 0.0), wrong_fraction=(0.0, 0.0), flip_probability=0.0)
    g = s.instances[0]
    r = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, EXACT)
    assert np.prod(r.deformation) == pytest.approx(1.0, abs=1e-12)
    big = refine_9d(s.points2d, 2.0 * s.points3d, s.K, g.rotation, 2.0 * g.translation, EXACT)
    np.testing.assert_allclose(big.deformation, r.deformation, rtol=1e-5)
    np.testing.assert_allclose(big.translation, 2.0 * r.translation, rtol=1e-5)


def test_refine_too_few_points_keeps_the_6d_pose():
    s = _scene()
    g = s.instances[0]
    r = refine_9d(s.points2d[:20], s.points3d[:20], s.K, g.rotation, g.translation)
    assert isinstance(r, Refined9D) and not r.refined
    np.testing.assert_array_equal(r.deformation, np.ones(3))
    np.testing.assert_array_equal(r.rotation, g.rotation)
    np.testing.assert_array_equal(r.translation, g.translation)
    assert r.inliers.shape == (20,)
    # points far from the pose are not selected either: same fallback, no exception
    r = refine_9d(s.points2d + 500.0, s.points3d, s.K, g.rotation, g.translation)
    assert not r.refined and r.num_inliers == 0


def test_refine_prior_shrinks_towards_the_prototype():
    s = make_scene(9, SceneOptions(num_instances=(1, 1), shape_deviation=0.15))
    g = s.instances[0]
    free = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, EXACT)
    strong = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, RefineOptions(prior_px=100.0))
    assert np.abs(np.log(strong.deformation)).max() < 0.2 * np.abs(np.log(free.deformation)).max()


def test_refine_is_deterministic():
    s = make_scene(3, SceneOptions(num_instances=(1, 1)))
    g = s.instances[0]
    a = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, RefineOptions(max_points=300))
    b = refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, RefineOptions(max_points=300))
    np.testing.assert_array_equal(a.deformation, b.deformation)
    np.testing.assert_array_equal(a.rotation, b.rotation)


def test_refine_after_extraction_improves_rotation():
    s = make_scene(12, SceneOptions(num_instances=(1, 1), shape_deviation=0.12))
    g = s.instances[0]
    h = get_solver("usac").estimate(s.points2d, s.points3d, s.K)
    r = refine_9d(s.points2d, s.points3d, s.K, h.rotation, h.translation)
    assert rotation_angle_deg(r.rotation, g.rotation) < rotation_angle_deg(h.rotation, g.rotation)


def test_stage_jacobians_match_finite_differences():
    # both stages' analytic Jacobians (left rotation perturbation, aspect, prior) against central differences
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 2.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    v = rng.uniform(-0.5, 0.5, (2, 5, 3))
    R = np.stack([_so3_exp(rng.normal(size=(1, 3)))[0] for _ in range(2)])
    t = np.array([[0.1, -0.2, 3.0], [0.0, 0.3, 2.5]])
    a = rng.normal(scale=0.1, size=(2, 2))
    pc = _rotate(R, v * np.exp(a @ _ASPECT_BASIS.T)[:, None, :]) + t[:, None, :]
    q = project_camera_points(pc, K)[0] + rng.normal(size=(2, 5, 2))
    batch = _Batch(q, v, np.ones((2, 10)), np.array([3.0, 5.0]))
    idx = np.arange(2)
    h = 1e-6
    for (fun, retract), state in (
        (_aspect_stage(batch, K, R, t), (a,)),
        (_pose_stage(batch, K, True), (R, t, a)),
        (_pose_stage(batch, K, False), (R, t, a)),
    ):
        _, JT = fun(state, idx)
        for j in range(JT.shape[1]):
            e = np.zeros((2, JT.shape[1]))
            e[:, j] = h
            num = (fun(retract(state, e), idx)[0] - fun(retract(state, -e), idx)[0]) / (2 * h)
            np.testing.assert_allclose(JT[:, j], num, rtol=1e-5, atol=1e-5)
    # the aspect basis spans the zero-sum log-deformations, orthonormally
    np.testing.assert_allclose(_ASPECT_BASIS.T @ _ASPECT_BASIS, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(_ASPECT_BASIS.sum(axis=0), 0.0, atol=1e-12)


def test_rodrigues_matches_opencv_near_and_far_from_zero():
    import cv2

    w = np.array([[0.0, 0.0, 0.0], [1e-6, -2e-6, 3e-6], [5e-5, 0.0, 0.0], [0.3, -1.2, 0.7], [0.0, 3.0, 0.0]])
    expected = np.stack([cv2.Rodrigues(x.reshape(3, 1))[0] for x in w])
    np.testing.assert_allclose(_so3_exp(w), expected, atol=1e-12)


def test_refine_many_equals_one_by_one():
    # the batch only shares array operations: each instance's result is that of refine_9d on its mask
    s = make_scene(5, SceneOptions(num_instances=(3, 3), shape_deviation=0.12))
    Rs = [g.rotation for g in s.instances]
    ts = [g.translation for g in s.instances]
    masks = np.stack([s.labels == i for i in range(3)] + [np.ones(len(s), bool)])
    Rs, ts = Rs + [Rs[0]], ts + [ts[0]]
    many = refine_9d_many(s.points2d, s.points3d, s.K, Rs, ts, masks)
    for r, R, t, mask in zip(many, Rs, ts, masks, strict=True):
        one = refine_9d(s.points2d[mask], s.points3d[mask], s.K, R, t)
        assert r.refined and one.refined
        np.testing.assert_allclose(r.deformation, one.deformation, rtol=1e-6)
        np.testing.assert_allclose(r.translation, one.translation, rtol=1e-6)
        np.testing.assert_array_equal(r.inliers[mask], one.inliers)
        assert not r.inliers[~mask].any()
    assert refine_9d_many(s.points2d, s.points3d, s.K, [], np.zeros((0, 3))) == []
    with pytest.raises(InputError, match="masks"):
        refine_9d_many(s.points2d, s.points3d, s.K, Rs, ts, masks[:, :10])


def test_refine_input_errors():
    s = _scene()
    g = s.instances[0]
    with pytest.raises(InputError, match="rotation"):
        refine_9d(s.points2d, s.points3d, s.K, 2.0 * g.rotation, g.translation)
    with pytest.raises(InputError, match="translation"):
        refine_9d(s.points2d, s.points3d, s.K, g.rotation, [np.nan, 0.0, 1.0])
    with pytest.raises(InputError, match="points3d"):
        refine_9d(s.points2d, s.points3d[:5], s.K, g.rotation, g.translation)
    with pytest.raises(InputError, match="options"):
        refine_9d(s.points2d, s.points3d, s.K, g.rotation, g.translation, {"threshold": 4.0})


def test_refine_options_defaults_pinned_and_bounds_walked():
    o = RefineOptions()
    assert (o.threshold, o.select_factor, o.max_points, o.min_points, o.loss) == (8.0, 3.0, 800, 32, "cauchy")
    assert (o.joint_aspect, o.max_log_deformation, o.deformation_prior, o.prior_px, o.seed) == (True, 1.0, 0.1, 0.15, 0)
    for name, b in RefineOptions.BOUNDS.items():
        bad = [b.low if b.low_open else (b.low - 1 if b.low is not None else None), "x"]
        for v in [x for x in bad if x is not None]:
            with pytest.raises(InputError, match=name):
                RefineOptions(**{name: v})
    with pytest.raises(InputError, match="loss"):
        RefineOptions(loss="l2")
    with pytest.raises(InputError, match="joint_aspect"):
        RefineOptions(joint_aspect=1)


@pytest.mark.parametrize("loss", ["linear", "soft_l1", "huber", "cauchy", "arctan"])
def test_robust_loss_derivatives(loss):
    # rho' and the curvature weight max(rho' + 2 z rho'', eps) against central differences of rho
    z = np.array([0.0, 0.3, 0.99, 1.7, 4.0, 30.0]) + 1e-3
    h = 1e-6
    rho, d1, curve = _robust(z, loss)
    _, d1_plus, _ = _robust(z + h, loss)
    _, d1_minus, _ = _robust(z - h, loss)
    np.testing.assert_allclose(d1, (_robust(z + h, loss)[0] - _robust(z - h, loss)[0]) / (2 * h), rtol=1e-5)
    d2 = (d1_plus - d1_minus) / (2 * h)
    np.testing.assert_allclose(curve, np.maximum(d1 + 2 * z * d2, np.finfo(float).eps), rtol=1e-4, atol=1e-9)
    assert _robust(np.zeros(1), loss)[0][0] == 0.0


@pytest.mark.parametrize("loss", ["cauchy", "soft_l1"])
def test_levenberg_marquardt_finds_scipys_least_squares_optimum(loss):
    # the same robust cost as scipy.optimize.least_squares (loss, f_scale = threshold): same minimiser
    from scipy.optimize import least_squares

    s = make_scene(6, SceneOptions(num_instances=(1, 1), shape_deviation=0.12, outlier_ratio=(0.3, 0.3)))
    g = s.instances[0]
    o = RefineOptions(loss=loss, tolerance=1e-10, max_nfev=200)
    n = 300
    batch = _Batch(s.points2d[None, :n], s.points3d[None, :n], np.ones((1, 2 * n)), np.array([7.0]))
    fun, retract = _pose_stage(batch, s.K, True)
    start = (g.rotation[None], g.translation[None], np.zeros((1, 2)))
    (R, t, a), _, _ = _levenberg_marquardt(fun, retract, start, o)

    def residuals(x):
        state = retract(start, x[None])
        return fun(state, np.arange(1))[0][0]

    ref = least_squares(residuals, np.zeros(8), loss=loss, f_scale=o.threshold, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    R_ref, t_ref, a_ref = retract(start, ref.x[None])
    assert rotation_angle_deg(R[0], R_ref[0]) < 1e-3  # both stop on a flat cost: agree to 1e-3 deg, 1e-5 rel.
    np.testing.assert_allclose(t[0], t_ref[0], rtol=1e-5)
    np.testing.assert_allclose(a[0], a_ref[0], atol=1e-5)
