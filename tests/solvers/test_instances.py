"""Multi-instance extraction: seeded scenes with known answers, degenerate inputs, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import project_points, rotation_angle_deg
from lightproto.solvers import (
    ExtractOptions,
    dbscan_labels,
    extract_instances,
    extract_instances_with_stats,
    get_solver,
    tanimoto,
    truncated_preferences,
)
from lightproto.testing import SceneOptions, box_prototype, make_scene, match_poses

K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
RIGID3 = SceneOptions(num_instances=(3, 3), shape_deviation=0.0, outlier_ratio=(0.5, 0.5))


def _match(hyps, scene):
    return match_poses([h.rotation for h in hyps], [h.translation for h in hyps], scene)


@pytest.fixture(scope="module")
def rigid_scene():
    return make_scene(11, RIGID3)


@pytest.fixture(scope="module")
def rigid_result(rigid_scene):
    s = rigid_scene
    return extract_instances_with_stats(s.points2d, s.points3d, s.K)


def test_extract_finds_every_rigid_instance(rigid_scene, rigid_result):
    hyps = rigid_result.hypotheses
    m = _match(hyps, rigid_scene)
    assert m.num_targets == 3
    assert m.recall == 1.0 and m.num_false_positives == 0
    assert max(m.rotation_errors) < 2.0 and max(m.translation_errors) < 0.02


def test_extract_masks_are_disjoint_over_all_points_and_sorted(rigid_scene, rigid_result):
    hyps = rigid_result.hypotheses
    masks = np.stack([h.inliers for h in hyps])
    assert masks.shape == (len(hyps), len(rigid_scene))
    assert masks.sum(axis=0).max() == 1
    scores = [h.score for h in hyps]
    assert scores == sorted(scores, reverse=True)
    assert all(h.score == h.num_inliers >= 32 for h in hyps)
    # each model's points are mostly true matches of one instance (brute-force label check)
    for h in hyps:
        lab = rigid_scene.labels[h.inliers]
        assert np.mean(lab == np.bincount(lab[lab >= 0]).argmax()) > 0.9


def test_extract_stats_are_consistent(rigid_result):
    st = rigid_result.stats
    assert st.accepted >= len(rigid_result.hypotheses) == 3
    assert st.proposals >= st.accepted
    assert st.eps > 0 and 0 < st.coherent <= st.num_points


def test_extract_is_deterministic(rigid_scene, rigid_result):
    s = rigid_scene
    again = extract_instances(s.points2d, s.points3d, s.K)
    assert len(again) == len(rigid_result.hypotheses)
    for a, b in zip(again, rigid_result.hypotheses, strict=True):
        np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_array_equal(a.inliers, b.inliers)


def test_extract_rejects_flip_patches_and_remnants():
    # a scene where every instance carries a large symmetric-flip patch; plain sequential
    # RANSAC fits those patches as extra instances 180 degrees away (SOLVER_NOTES §2.4)
    opts = SceneOptions(
        num_instances=(2, 2),
        shape_deviation=0.0,
        flip_probability=1.0,
        flip_fraction=(0.25, 0.25),
        outlier_ratio=(0.4, 0.4),
    )
    scene = make_scene(5, opts)
    hyps = extract_instances(scene.points2d, scene.points3d, scene.K)
    m = _match(hyps, scene)
    assert m.recall == 1.0
    assert m.num_false_positives == 0
    for h in hyps:
        assert np.mean(scene.flipped[h.inliers]) < 0.05


def test_clear_remnants_saves_proposals_and_finds_the_same_instances():
    """Withdrawing a remnant's seeds inside its host's box: fewer proposals, the same instances found."""
    opts = SceneOptions(
        num_instances=(2, 3), shape_deviation=0.0, flip_probability=1.0, flip_fraction=(0.25, 0.35),
        outlier_ratio=(0.4, 0.4),
    )
    # per setting: proposals, remnants rejected, targets recovered, false positives
    totals = {False: [0, 0, 0, 0], True: [0, 0, 0, 0]}
    targets = 0
    for seed in range(7):  # seeded flip-patch scenes; every one has remnants to reject
        scene = make_scene(seed, opts)
        for clear in (False, True):
            out = extract_instances_with_stats(scene.points2d, scene.points3d, scene.K,
                                               options=ExtractOptions(clear_remnants=clear))
            m = _match(out.hypotheses, scene)
            t = totals[clear]
            t[0] += out.stats.proposals
            t[1] += out.stats.rejected.get("silhouette", 0)
            t[2] += len(m.pairs)
            t[3] += m.num_false_positives
        targets += m.num_targets
    assert totals[True][0] < totals[False][0] and totals[True][1] < totals[False][1]
    assert totals[True][2] >= totals[False][2] >= 0.9 * targets  # no instance lost (all found here)
    assert totals[True][3] <= totals[False][3]


def test_extract_with_colmap_backend(rigid_scene):
    s = rigid_scene
    hyps = extract_instances(s.points2d, s.points3d, s.K, solver=get_solver("colmap"))
    m = _match(hyps, s)
    assert m.recall == 1.0 and m.num_false_positives == 0


def test_extract_sparse_unstructured_input_falls_back():
    # a user's sparse matches: random object points, no local consistency to use
    rng = np.random.default_rng(3)
    X = rng.uniform(-0.5, 0.5, (300, 3))
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    t = np.array([0.2, 0.1, 3.0])
    uv = project_points(X, R, t, K) + rng.normal(0.0, 1.0, (300, 2))
    outl = rng.uniform([0, 0], [640, 480], (300, 2))
    p2 = np.concatenate([uv, outl])
    p3 = np.concatenate([X, rng.uniform(-0.5, 0.5, (300, 3))])
    result = extract_instances_with_stats(p2, p3, K)
    assert len(result.hypotheses) == 1
    assert rotation_angle_deg(result.hypotheses[0].rotation, R) < 1.0


@pytest.mark.parametrize("n", [500, 5000])
def test_extract_pure_outliers_gives_nothing(n):
    rng = np.random.default_rng(n)
    verts = box_prototype()
    p2 = rng.uniform([0, 0], [640, 480], (n, 2))
    p3 = verts[rng.integers(len(verts), size=n)]
    assert extract_instances(p2, p3, K) == []


@pytest.mark.parametrize("n", [0, 1, 5, 31])
def test_extract_too_few_points_gives_nothing(n, rigid_scene):
    s = rigid_scene
    assert extract_instances(s.points2d[:n], s.points3d[:n], s.K) == []


def test_extract_collinear_points_gives_nothing():
    s = np.linspace(-0.5, 0.5, 400)
    X = np.column_stack([s, 0.2 * s, 0.1 * s])
    uv = project_points(X, np.eye(3), [0.0, 0.0, 2.5], K)
    assert extract_instances(uv, X, K) == []


def test_extract_identical_pixels_gives_nothing():
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (100, 3))
    assert extract_instances(np.full((100, 2), 100.0), X, K) == []


def test_extract_max_instances_and_min_points(rigid_scene):
    s = rigid_scene
    one = extract_instances(s.points2d, s.points3d, s.K, max_instances=1)
    assert len(one) == 1
    assert extract_instances(s.points2d, s.points3d, s.K, min_points=len(s) + 1) == []


def test_extract_argument_errors(rigid_scene):
    s = rigid_scene
    with pytest.raises(InputError, match="solver"):
        extract_instances(s.points2d, s.points3d, s.K, solver="usac")
    with pytest.raises(InputError, match="min_points"):
        extract_instances(s.points2d, s.points3d, s.K, min_points=3)
    with pytest.raises(InputError, match="max_instances"):
        extract_instances(s.points2d, s.points3d, s.K, max_instances=0)
    with pytest.raises(InputError, match="options"):
        extract_instances(s.points2d, s.points3d, s.K, options={"seed": 1})
    with pytest.raises(InputError, match="points3d"):
        extract_instances(s.points2d, s.points3d[:-1], s.K)


def test_extract_options_defaults_pinned_and_bounds_walked():
    o = ExtractOptions()
    assert (o.eps_factor, o.min_samples, o.disc_factor, o.clear_factor) == (2.5, 4, 1.5, 3.0)
    assert (o.dup_fraction, o.dup_distance, o.max_failures, o.proposal_cap, o.seed) == (0.3, 0.2, 1, 3000, 0)
    for name, b in ExtractOptions.BOUNDS.items():
        bad = [b.low - 1 if b.low is not None else None, b.high + 1 if b.high is not None else None, "x"]
        for v in [x for x in bad if x is not None]:
            with pytest.raises(InputError, match=name):
                ExtractOptions(**{name: v})
    for name in ExtractOptions.FLAGS:
        with pytest.raises(InputError, match=name):
            ExtractOptions(**{name: 0})


def test_dbscan_matches_scikit_learn():
    from sklearn.cluster import DBSCAN

    rng = np.random.default_rng(0)
    pts = np.concatenate(
        [rng.normal(c, 3.0, (150, 2)) for c in ([0, 0], [40, 0], [0, 60])] + [rng.uniform(-30, 90, (80, 2))]
    )
    ours = dbscan_labels(pts, 4.0, 4)
    ref = DBSCAN(eps=4.0, min_samples=4).fit(pts)
    core = np.zeros(len(pts), bool)
    core[ref.core_sample_indices_] = True
    np.testing.assert_array_equal(ours == -1, ref.labels_ == -1)
    # the same partition of core points (labels may be numbered differently)
    pairs = {(a, b) for a, b in zip(ours[core], ref.labels_[core], strict=True)}
    assert len(pairs) == len(set(ours[core])) == len(set(ref.labels_[core]))
    # a border point joins one of the clusters of its core neighbours
    for i in np.flatnonzero(~core & (ours >= 0)):
        near = core & (np.linalg.norm(pts - pts[i], axis=1) <= 4.0)
        assert ours[i] in set(ours[near])


def test_dbscan_edge_cases():
    assert dbscan_labels(np.zeros((0, 2)), 1.0).shape == (0,)
    np.testing.assert_array_equal(dbscan_labels([[0.0, 0.0], [10.0, 0.0]], 1.0, 2), [-1, -1])
    np.testing.assert_array_equal(dbscan_labels([[0.0, 0.0], [0.5, 0.0]], 1.0, 2), [0, 0])
    with pytest.raises(InputError, match="eps"):
        dbscan_labels([[0.0, 0.0]], 0.0)


def test_preferences_and_tanimoto_known_answers():
    # Progressive-X: p = max(0, 1 - r^2 / (9/4 thr^2)); at r = 1.5 thr it vanishes
    np.testing.assert_allclose(truncated_preferences([0.0, 2.0, 6.0, 7.0], 4.0), [1.0, 1 - 4 / 36, 0.0, 0.0])
    assert tanimoto([1.0, 0.0], [0.0, 1.0]) == 0.0
    assert tanimoto([0.5, 0.5], [0.5, 0.5]) == 1.0
    assert tanimoto([0.0, 0.0], [0.0, 0.0]) == 0.0
    with pytest.raises(InputError, match="b"):
        tanimoto([1.0], [1.0, 2.0])


def test_extract_object_point_unit_does_not_matter(rigid_scene, rigid_result):
    # 3D distances are in object diagonals: metric object points (x 0.25) give the same instances
    s = rigid_scene
    metric = extract_instances(s.points2d, 0.25 * s.points3d, s.K)
    assert len(metric) == len(rigid_result.hypotheses)
    for a, b in zip(metric, rigid_result.hypotheses, strict=True):
        assert rotation_angle_deg(a.rotation, b.rotation) < 0.05
        np.testing.assert_allclose(a.translation, 0.25 * b.translation, rtol=1e-3)
        assert np.mean(a.inliers == b.inliers) > 0.99


def test_fill_holes_matches_scipy():
    # the claimed-footprint hole filling is scipy.ndimage.binary_fill_holes (default 4-connected structure)
    from scipy.ndimage import binary_fill_holes

    from lightproto.solvers.instances import _fill_holes

    rng = np.random.default_rng(5)
    for shape, p in [((1, 1), 0.5), ((3, 4), 0.6), ((17, 23), 0.45), ((40, 31), 0.6), ((25, 25), 0.75)]:
        for _ in range(5):
            mask = rng.random(shape) < p
            np.testing.assert_array_equal(_fill_holes(mask), binary_fill_holes(mask))
    ring = np.ones((5, 5), bool)
    ring[2, 2] = False
    assert _fill_holes(ring).all()
