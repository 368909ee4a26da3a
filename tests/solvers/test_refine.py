"""9D refinement: known deformations, the fixed overall scale, fallbacks, Jacobians, errors."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import rotation_angle_deg
from lightproto.solvers import Refined9D, RefineOptions, get_solver, refine_9d
from lightproto.solvers.refine import _ASPECT_BASIS, _chain, _project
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


def test_projection_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 2.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    pc = rng.uniform([-0.5, -0.5, 2.0], [0.5, 0.5, 3.0], (5, 3))
    D = rng.normal(size=(5, 3, 4))  # d pc / d params
    J = _chain(pc, K, D)
    h = 1e-6
    for j in range(4):
        num = (_project(pc + h * D[:, :, j], K) - _project(pc - h * D[:, :, j], K)).ravel() / (2 * h)
        np.testing.assert_allclose(J[:, j], num, rtol=1e-6, atol=1e-6)
    # the aspect basis spans the zero-sum log-deformations, orthonormally
    np.testing.assert_allclose(_ASPECT_BASIS.T @ _ASPECT_BASIS, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(_ASPECT_BASIS.sum(axis=0), 0.0, atol=1e-12)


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
