"""Single-model PnP solvers: known answers, degenerate inputs, conventions, options, errors."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import intrinsics_for_stride, project_points, rotation_angle_deg
from lightproto.solvers import (
    SOLVERS,
    ColmapOptions,
    PoseSolver,
    UsacOptions,
    get_solver,
    has_3d_spread,
    has_image_spread,
    polish_pose,
    reprojection_errors,
)
from lightproto.testing import SceneOptions, make_scene, residuals_at_truth
from lightproto.types import Camera

K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
NAMES = sorted(SOLVERS)


def _rot(rvec):
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


def _object(n=400, seed=0, outliers=0.0, noise=0.0):
    """Random points in a unit cube seen from 2.5 units, with a share of random pixels."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (n, 3))
    R = _rot([0.3, -0.5, 0.2])
    t = np.array([0.1, -0.05, 2.5])
    uv = project_points(X, R, t, K) + rng.normal(0.0, noise, (n, 2))
    bad = rng.random(n) < outliers
    uv[bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
    return uv, X, R, t, ~bad


@pytest.mark.parametrize("name", NAMES)
def test_estimate_noise_free_known_pose(name):
    uv, X, R, t, _ = _object()
    hyp = get_solver(name).estimate(uv, X, K)
    assert hyp is not None
    assert rotation_angle_deg(hyp.rotation, R) < 1e-4
    np.testing.assert_allclose(hyp.translation, t, atol=1e-6)
    assert hyp.inliers.dtype == bool and hyp.inliers.shape == (400,) and hyp.inliers.all()
    assert hyp.score == 400.0
    np.testing.assert_allclose(hyp.rotation @ hyp.rotation.T, np.eye(3), atol=1e-10)


@pytest.mark.parametrize("name", NAMES)
def test_estimate_with_half_outliers(name):
    uv, X, R, t, good = _object(n=1000, seed=1, outliers=0.5, noise=1.0)
    hyp = get_solver(name, threshold=4.0).estimate(uv, X, K)
    assert hyp is not None
    assert rotation_angle_deg(hyp.rotation, R) < 0.5
    assert np.linalg.norm(hyp.translation - t) < 0.01 * np.linalg.norm(t)
    # the mask is over the input rows: nearly all true matches in, nearly no random pixel in
    assert np.mean(hyp.inliers[good]) > 0.95
    assert np.mean(hyp.inliers[~good]) < 0.02


@pytest.mark.parametrize("name", NAMES)
def test_estimate_is_deterministic(name):
    uv, X, *_ = _object(n=600, seed=2, outliers=0.4, noise=1.5)
    s = get_solver(name, seed=3)
    a, b = s.estimate(uv, X, K), s.estimate(uv, X, K)
    np.testing.assert_array_equal(a.rotation, b.rotation)
    np.testing.assert_array_equal(a.translation, b.translation)
    np.testing.assert_array_equal(a.inliers, b.inliers)


@pytest.mark.parametrize("name", NAMES)
def test_estimate_ignores_correspondence_order(name):
    uv, X, R, t, _ = _object(n=600, seed=4, outliers=0.3, noise=1.0)
    perm = np.random.default_rng(0).permutation(len(uv))
    a = get_solver(name).estimate(uv, X, K)
    b = get_solver(name).estimate(uv[perm], X[perm], K)
    assert rotation_angle_deg(a.rotation, b.rotation) < 0.1
    np.testing.assert_allclose(a.translation, b.translation, atol=2e-3)
    assert abs(a.num_inliers - b.num_inliers) <= 3


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("n", [0, 1, 3, 4, 5, 31])
def test_estimate_too_few_points_is_none(name, n):
    uv, X, *_ = _object(n=max(n, 1))
    assert get_solver(name).estimate(uv[:n], X[:n], K) is None


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("n", [500, 5000])
def test_estimate_pure_outliers_is_none(name, n):
    # raw USAC and pycolmap both return a 3-4 inlier "success" here (SOLVER_NOTES §1.1, §1.2)
    rng = np.random.default_rng(n)
    uv = rng.uniform([0, 0], [640, 480], (n, 2))
    X = rng.uniform(-0.5, 0.5, (n, 3))
    assert get_solver(name).estimate(uv, X, K) is None


@pytest.mark.parametrize("name", NAMES)
def test_estimate_collinear_points_is_none(name):
    # every backend fits 300 collinear points with all of them "inliers" (SOLVER_NOTES §2.4)
    s = np.linspace(-0.5, 0.5, 300)
    X = np.column_stack([s, 0.3 * s, -0.2 * s])
    uv = project_points(X, _rot([0.2, 0.1, 0.0]), [0.0, 0.0, 2.5], K)
    assert get_solver(name).estimate(uv, X, K) is None


@pytest.mark.parametrize("name", NAMES)
def test_estimate_planar_points_are_fine(name):
    rng = np.random.default_rng(5)
    X = np.column_stack([rng.uniform(-0.5, 0.5, 300), rng.uniform(-0.5, 0.5, 300), np.zeros(300)])
    R, t = _rot([0.4, 0.2, 0.1]), np.array([0.0, 0.1, 2.0])
    hyp = get_solver(name).estimate(project_points(X, R, t, K), X, K)
    assert hyp is not None and rotation_angle_deg(hyp.rotation, R) < 1e-3


@pytest.mark.parametrize("name", NAMES)
def test_estimate_identical_pixels_is_none(name):
    X = np.random.default_rng(6).uniform(-0.5, 0.5, (100, 3))
    assert get_solver(name).estimate(np.full((100, 2), 320.0), X, K) is None


def test_colmap_pinhole_camera_matches_opencv():
    # SOLVER_NOTES §4.3.8: PINHOLE built from fx, fy, cx, cy, not COLMAP's w/2 principal point
    uv, X, R, t, _ = _object(n=300, seed=7)
    a = get_solver("usac").estimate(uv, X, K)
    b = get_solver("colmap").estimate(uv, X, K)
    assert rotation_angle_deg(a.rotation, b.rotation) < 1e-4
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-6)
    # the wrong reading (principal point moved by half a pixel) gives a visibly different pose
    K_half = K.copy()
    K_half[:2, 2] += 0.5
    c = get_solver("colmap").estimate(uv, X, K_half)
    assert np.linalg.norm(c.translation - t) > 1e-3


def test_stride_convention_cell_centres_with_full_resolution_K():
    # a noise-free 1/4-res scene at u = 4 j + 1.5 projects exactly with the full-res K
    scene = make_scene(0, SceneOptions(noise_px=(0.0, 0.0), quantize=False, outlier_ratio=(0.0, 0.0)))
    assert np.nanmax(residuals_at_truth(scene)) < 0.01
    # in cell units, intrinsics_for_stride is exact, plain K / 4 is off by 0.375 cells per axis
    cells = scene.points2d.copy()
    cells = (cells - 1.5) / 4.0
    good = residuals_at_truth(dataclasses.replace(scene, points2d=cells), intrinsics_for_stride(scene.K, 4))
    K_plain = scene.K.copy()
    K_plain[:2] /= 4.0
    K_plain[2] = [0.0, 0.0, 1.0]
    bad = residuals_at_truth(dataclasses.replace(scene, points2d=cells), K_plain)
    assert np.nanmax(good) < 1e-3
    np.testing.assert_allclose(np.nanmedian(bad), 0.375 * np.sqrt(2.0), atol=1e-6)


def test_reprojection_errors_known_answer_and_behind_camera():
    # fx 577.5, cx 319.5: (0.1, 0, 0) at depth 2 projects to u = 577.5 * 0.05 + 319.5 = 348.375
    e = reprojection_errors(
        [[348.375, 243.5], [0.0, 0.0]], [[0.1, 0.0, 0.0], [0.0, 0.0, -3.0]], K, np.eye(3), [0, 0, 2]
    )
    np.testing.assert_allclose(e[0], 4.0)
    assert e[1] == np.inf


def test_residuals_method_matches_function():
    uv, X, R, t, _ = _object(n=50, seed=8, noise=2.0)
    s = get_solver("usac")
    hyp = s.estimate(uv, X, K)
    np.testing.assert_allclose(s.residuals(uv, X, K, hyp), reprojection_errors(uv, X, K, hyp.rotation, hyp.translation))


def test_polish_pose_recovers_from_perturbed_start():
    uv, X, R, t, _ = _object(n=200, seed=9)
    hyp = polish_pose(uv, X, K, _rot([0.31, -0.5, 0.2]), t + 0.02, threshold=50.0)
    assert rotation_angle_deg(hyp.rotation, R) < 1e-5
    assert polish_pose(uv[:3], X[:3], K, R, t) is None


def test_spread_predicates():
    assert not has_3d_spread(np.outer(np.arange(10.0), [1.0, 2.0, 3.0]))
    assert has_3d_spread(np.random.default_rng(0).normal(size=(10, 3)))
    assert not has_image_spread(np.outer(np.arange(10.0), [1.0, 0.5]))
    assert not has_3d_spread(np.zeros((2, 3)))


@pytest.mark.parametrize("name", NAMES)
def test_solvers_satisfy_protocol_and_accept_camera(name):
    s = get_solver(name)
    assert isinstance(s, PoseSolver)
    uv, X, R, t, _ = _object(n=100, seed=10)
    cam = Camera(577.5, 577.5, 319.5, 239.5)
    assert rotation_angle_deg(s.estimate(uv, X, cam).rotation, R) < 1e-4


def test_get_solver_unknown_name_lists_valid_ones():
    with pytest.raises(InputError, match="solver must be one of 'colmap', 'usac', got 'magsac'"):
        get_solver("magsac")


def test_get_solver_unknown_option_is_named():
    with pytest.raises(InputError, match="thresh"):
        get_solver("usac", thresh=4.0)
    with pytest.raises(InputError, match="refine"):
        get_solver("usac", refine=False)  # a colmap-only option


def test_options_defaults_are_pinned():
    assert UsacOptions() == UsacOptions(
        threshold=8.0,
        confidence=0.999,
        max_iters=1000,
        seed=0,
        min_inliers=32,
        min_spread=0.05,
        lm_rounds=2,
        sampler="uniform",
        lo_iterations=0,
        lo_sample_size=20,
    )
    assert ColmapOptions() == ColmapOptions(
        threshold=8.0,
        confidence=0.999,
        max_iters=1000,
        seed=0,
        min_inliers=32,
        min_spread=0.05,
        lm_rounds=2,
        refine=True,
        num_threads=1,
    )
    # one default each: get_solver without options gives the dataclass defaults
    assert get_solver("usac").options == UsacOptions()
    assert get_solver("colmap").options == ColmapOptions()


def _bad_values(b):
    """Values just outside an Interval, plus a non-number."""
    out = ["x"]
    if b.low is not None:
        out.append(b.low if b.low_open else b.low - 1)
    if b.high is not None:
        out.append(b.high if b.high_open else b.high + 1)
    if b.integer:
        out.append((b.low or 0) + 1.5)
    return out


@pytest.mark.parametrize("cls", [UsacOptions, ColmapOptions])
def test_options_bounds_table_rejects_each_field(cls):
    for name, b in cls.BOUNDS.items():
        for v in _bad_values(b):
            with pytest.raises(InputError, match=name):
                cls(**{name: v})
    for name in getattr(cls, "FLAGS", ()):
        with pytest.raises(InputError, match=name):
            cls(**{name: 1})
    for name in getattr(cls, "CHOICES", {}):
        with pytest.raises(InputError, match=name):
            cls(**{name: "nope"})


def test_options_behave_as_values():
    o = UsacOptions(threshold=4.0)
    assert o == UsacOptions(threshold=4.0) and o != UsacOptions()
    assert pickle.loads(pickle.dumps(o)) == o
    assert UsacOptions(**dataclasses.asdict(o)) == o
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.threshold = 5.0  # type: ignore[misc]
    with pytest.raises(InputError, match="confidence"):
        dataclasses.replace(o, confidence=1.0)
    assert isinstance(UsacOptions(max_iters=100.0).max_iters, int)


def test_with_seed_keeps_other_options():
    s = get_solver("usac", threshold=5.0, seed=1).with_seed(7)
    assert s.options == UsacOptions(threshold=5.0, seed=7)


@pytest.mark.parametrize("name", NAMES)
def test_estimate_input_errors_name_the_argument(name):
    s = get_solver(name)
    uv, X, *_ = _object(n=40)
    with pytest.raises(InputError, match="points2d"):
        s.estimate(uv[:, :1], X, K)
    with pytest.raises(InputError, match="points3d"):
        s.estimate(uv, X[:10], K)
    with pytest.raises(InputError, match="points3d"):
        s.estimate(uv, X[:, :2], K)
    with pytest.raises(InputError, match="K"):
        s.estimate(uv, X, np.eye(2))
    bad = uv.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="points2d"):
        s.estimate(bad, X, K)


def test_solver_options_type_is_checked():
    from lightproto.solvers import UsacSolver

    with pytest.raises(InputError, match="options"):
        UsacSolver(ColmapOptions())


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_one_blas_thread_limits_nests_and_restores():
    from lightproto.solvers.pose import one_blas_thread

    before = _blas_threads()
    with one_blas_thread():
        assert set(_blas_threads()) <= {1}
        with one_blas_thread():
            assert set(_blas_threads()) <= {1}
        assert set(_blas_threads()) <= {1}  # the inner exit restores the outer limit
        with pytest.raises(ValueError), one_blas_thread():
            raise ValueError("inner failure")
        assert set(_blas_threads()) <= {1}
    assert _blas_threads() == before
    with pytest.raises(ValueError), one_blas_thread():
        raise ValueError("outer failure")
    assert _blas_threads() == before


def test_with_seed_is_part_of_the_protocol_and_used_per_proposal():
    from lightproto.solvers import UsacSolver, extract_instances, extract_instances_with_stats

    class NoReseed:  # the protocol before with_seed joined it
        threshold = 8.0

        def estimate(self, points2d, points3d, K):
            return None

        def residuals(self, points2d, points3d, K, hyp):
            return np.zeros(len(points2d))

    assert not isinstance(NoReseed(), PoseSolver)
    with pytest.raises(InputError, match="with_seed"):
        extract_instances(np.zeros((40, 2)), np.zeros((40, 3)), K, solver=NoReseed())
    seeds: list = []

    class Recording(UsacSolver):
        def with_seed(self, seed):
            seeds.append(seed)
            return super().with_seed(seed)

    base = Recording(UsacOptions(seed=3))
    assert base.with_seed(9).options.seed == 9 and base.options.seed == 3
    seeds.clear()
    scene = make_scene(1, SceneOptions(num_instances=(2, 2), shape_deviation=0.0))
    out = extract_instances_with_stats(scene.points2d, scene.points3d, scene.K, solver=base)
    assert len(seeds) == out.stats.proposals + out.stats.local_refits and len(set(seeds)) == len(seeds)
