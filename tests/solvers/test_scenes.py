"""The synthetic correspondence scenes of lightproto.testing: brute-force and known-answer checks."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import rotation_about_y
from lightproto.testing import SceneOptions, box_prototype, make_scene, match_poses, residuals_at_truth


def test_box_prototype_is_a_symmetric_face_grid_with_unit_diagonal():
    v = box_prototype()
    half = np.abs(v).max(axis=0)
    assert np.linalg.norm(2 * half) == pytest.approx(1.0)
    on_face = np.isclose(np.abs(v), half).any(axis=1)
    assert on_face.all()
    # the flip (x, y, z) -> (-x, y, -z) maps the vertex set onto itself
    flipped = v * [-1.0, 1.0, -1.0]
    d = np.linalg.norm(flipped[:, None] - v[None], axis=2).min(axis=1)
    assert d.max() < 1e-12
    with pytest.raises(InputError, match="extents"):
        box_prototype([1.0, -1.0, 1.0])


def test_scene_is_deterministic_and_seed_dependent():
    a, b, c = make_scene(4), make_scene(4), make_scene(5)
    np.testing.assert_array_equal(a.points2d, b.points2d)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert len(a) != len(c) or not np.array_equal(a.points2d, c.points2d)


def test_scene_ray_casting_matches_a_per_ray_loop():
    s = make_scene(2, SceneOptions(num_instances=(3, 3), noise_px=(0.0, 0.0), outlier_ratio=(0.0, 0.0)))
    K = s.K
    half = np.abs(s.vertices).max(axis=0)
    rows = np.random.default_rng(0).choice(len(s), size=60, replace=False)
    for i in rows:
        u, v = s.points2d[i]
        d = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        best, owner = np.inf, -1
        for k, inst in enumerate(s.instances):
            o, dd = -inst.rotation.T @ inst.translation, inst.rotation.T @ d
            h = half * inst.deformation
            lo, hi = -np.inf, np.inf
            for ax in range(3):
                if abs(dd[ax]) < 1e-15:
                    if abs(o[ax]) > h[ax]:
                        lo, hi = np.inf, -np.inf
                    continue
                t1, t2 = sorted(((-h[ax] - o[ax]) / dd[ax], (h[ax] - o[ax]) / dd[ax]))
                lo, hi = max(lo, t1), min(hi, t2)
            if lo <= hi and lo > 0 and lo < best:
                best, owner = lo, k
        assert owner == s.owner[i]


def test_scene_true_matches_project_to_their_pixels():
    s = make_scene(3, SceneOptions(noise_px=(0.0, 0.0), quantize=False))
    r = residuals_at_truth(s)
    assert np.nanmax(r) < 1e-9
    assert np.isnan(r[s.labels < 0]).all()


def test_scene_outlier_ratio_and_labels():
    s = make_scene(7, SceneOptions(outlier_ratio=(0.6, 0.6)))
    assert s.outlier_ratio == pytest.approx(0.6, abs=0.01)
    assert (s.labels[s.flipped] == -1).all()
    assert ((s.labels >= 0) <= (s.owner >= 0)).all()
    counts = [inst.num_correct for inst in s.instances]
    assert counts == [int(np.sum(s.labels == k)) for k in range(len(s.instances))]
    np.testing.assert_allclose([np.prod(i.deformation) for i in s.instances], 1.0)


def test_scene_grid_pixels_are_cell_centres():
    s = make_scene(1, SceneOptions(noise_px=(0.0, 0.0), stride=4))
    np.testing.assert_allclose(np.mod(s.points2d - 1.5, 4.0), 0.0, atol=1e-9)


def test_scene_options_are_checked():
    with pytest.raises(InputError, match="shape_deviation"):
        SceneOptions(shape_deviation=-0.1)
    with pytest.raises(InputError, match="outlier_ratio"):
        SceneOptions(outlier_ratio=(0.5, 0.4))
    with pytest.raises(InputError, match="seed"):
        make_scene(-1)


def test_match_poses_greedy_one_to_one():
    s = make_scene(0, SceneOptions(num_instances=(2, 2)))
    g0, g1 = s.instances
    assert len(s.targets()) == 2
    far = g0.translation * 1.5
    tilted = g0.rotation @ rotation_about_y(np.radians(12.0))
    m = match_poses(
        [g1.rotation, tilted, g0.rotation, g0.rotation], [g1.translation, g0.translation, g0.translation, far], s
    )
    assert m.pairs == [(0, 1), (2, 0)]
    assert m.num_false_positives == 2 and m.recall == 1.0
    assert match_poses([], [], s).recall == 0.0
