from __future__ import annotations

import math

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.metrics import average_precision, box_iou, normalize_rt, rotation_error_deg, rt_scale, shift_error

from .casefiles import rotation, rt


def _ry(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def _rx(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])


def _corner_iou(RT_1, size_1, RT_2, size_2):
    """Brute-force reference: map the 8 corners homogeneously, take per-axis min/max, intersect."""

    def box(RT, size):
        c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]) * size
        h = RT @ np.vstack([c.T, np.ones(8)])
        pts = (h[:3] / h[3]).T
        return pts.min(0), pts.max(0)

    lo1, hi1 = box(RT_1, size_1)
    lo2, hi2 = box(RT_2, size_2)
    d = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
    inter = 0.0 if (d < 0).any() else float(np.prod(d))
    return inter / (np.prod(hi1 - lo1) + np.prod(hi2 - lo2) - inter)


def _corner_sym_iou(RT_1, size_1, RT_2, size_2):
    best = 0.0
    for k in range(20):
        spin = np.eye(4)
        spin[:3, :3] = _ry(360.0 * k / 20)
        v = _corner_iou(RT_1 @ spin, size_1, RT_2, size_2)
        best = v if v > best else best
    return best


# ------------------------------------------------------------------------------------------ IoU
def test_box_iou_half_shifted_unit_cubes_is_one_third():
    a, b = np.eye(4), np.eye(4)
    b[0, 3] = 0.5
    assert box_iou(a, [1, 1, 1], b, [1, 1, 1]) == pytest.approx(1 / 3, abs=1e-15)


def test_box_iou_known_answers():
    eye = np.eye(4)
    far = rt(np.eye(3), 1.0, [3.0, 0.0, 0.0])
    touching = rt(np.eye(3), 1.0, [1.0, 0.0, 0.0])
    assert box_iou(eye, [1, 2, 3], eye, [1, 2, 3]) == pytest.approx(1.0, abs=1e-15)
    assert box_iou(eye, [1, 1, 1], far, [1, 1, 1]) == 0.0
    assert box_iou(eye, [1, 1, 1], touching, [1, 1, 1]) == 0.0
    assert box_iou(eye, [1, 1, 1], eye, [2, 2, 2]) == pytest.approx(1 / 8, abs=1e-15)  # contained
    # the scale lives in the RT: s = 2 with size 1 is the box of size 2
    assert box_iou(rt(np.eye(3), 2.0, [0, 0, 0]), [1, 1, 1], eye, [1, 1, 1]) == pytest.approx(1 / 8, abs=1e-15)


def test_box_iou_is_camera_axis_aligned_not_oriented():
    # Convention pin (Q9): the rotated box is replaced by its camera-axis-aligned enclosure.
    size = [1.0, 0.5, 1.0]
    turned_90 = rt(_ry(90.0), 1.0, [0, 0, 0])
    turned_45 = rt(_ry(45.0), 1.0, [0, 0, 0])
    assert box_iou(turned_90, size, np.eye(4), size) == pytest.approx(1.0, abs=1e-12)
    # at 45 degrees the enclosure is sqrt(2) x 0.5 x sqrt(2) around the gt box: IoU 1/2 (an oriented IoU
    # would give 0.828)
    assert box_iou(turned_45, size, np.eye(4), size) == pytest.approx(0.5, abs=1e-12)


def test_box_iou_symmetric_sweep_rotates_the_prediction_about_its_own_y():
    size = [1.0, 1.0, 0.4]
    tilt = _rx(30.0)  # the prediction's own y axis is tilted: a camera-y sweep would not recover it
    pred = rt(tilt @ _ry(36.0), 0.2, [0.01, 0.0, 1.0])
    gt = rt(tilt, 0.2, [0.01, 0.0, 1.0])
    assert box_iou(pred, size, gt, size) < 0.9
    assert box_iou(pred, size, gt, size, symmetric=True) == pytest.approx(1.0, abs=1e-12)
    # 45 degrees is not on the 18 degree grid: the best step leaves 9 degrees
    off_grid = rt(tilt @ _ry(45.0), 0.2, [0.01, 0.0, 1.0])
    assert box_iou(off_grid, size, gt, size, symmetric=True) < 1 - 1e-3


def test_box_iou_matches_corner_brute_force():
    rng = np.random.default_rng(1)
    n = 60
    P = np.array([rt(rotation(rng), rng.uniform(0.1, 0.3), rng.normal(0, 0.03, 3) + [0, 0, 1]) for _ in range(n)])
    G = np.array([rt(rotation(rng), rng.uniform(0.1, 0.3), rng.normal(0, 0.03, 3) + [0, 0, 1]) for _ in range(n)])
    ps, gs = rng.uniform(0.3, 0.9, (n, 3)), rng.uniform(0.3, 0.9, (n, 3))
    sym = rng.random(n) < 0.5
    got = box_iou(P, ps, G, gs, sym)
    ref = [(_corner_sym_iou if s else _corner_iou)(P[i], ps[i], G[i], gs[i]) for i, s in enumerate(sym)]
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert 0.05 < np.mean(got) < 0.95  # a meaningful spread, not all 0 or all 1


def test_box_iou_of_spread_pairs_matches_brute_force_exactly_at_zero():
    # Far-apart pairs are skipped as non-overlapping: the result must still be the brute force's,
    # including pairs just touching or just overlapping, with and without the y sweep.
    rng = np.random.default_rng(11)
    n = 400
    P = np.array([rt(rotation(rng), 0.2, rng.uniform(-0.25, 0.25, 3) + [0, 0, 1]) for _ in range(n)])
    G = np.array([rt(rotation(rng), 0.2, [0, 0, 1]) for _ in range(n)])
    ps, gs = rng.uniform(0.2, 0.7, (n, 3)), rng.uniform(0.2, 0.7, (n, 3))
    sym = rng.random(n) < 0.5
    got = box_iou(P, ps, G, gs, sym)
    ref = np.array([(_corner_sym_iou if s else _corner_iou)(P[i], ps[i], G[i], gs[i]) for i, s in enumerate(sym)])
    np.testing.assert_allclose(got, ref, atol=1e-12)
    np.testing.assert_array_equal(got == 0, ref == 0)
    assert 0.2 < (ref == 0).mean() < 0.9 and (ref > 0).sum() > 40


def test_box_iou_broadcasts_one_gt_against_many_predictions():
    rng = np.random.default_rng(2)
    P = np.array([rt(rotation(rng), 0.2, [0, 0, 1]) for _ in range(5)])
    gt = rt(np.eye(3), 0.2, [0, 0, 1])
    got = box_iou(P, [0.5, 0.6, 0.7], gt, [0.5, 0.6, 0.7])
    assert got.shape == (5,)
    np.testing.assert_allclose(got, [box_iou(p, [0.5, 0.6, 0.7], gt, [0.5, 0.6, 0.7]) for p in P], atol=0)


def test_symmetric_iou_is_invariant_to_spinning_the_prediction_by_grid_steps():
    rng = np.random.default_rng(3)
    for _ in range(10):
        R, size = rotation(rng), rng.uniform(0.3, 0.9, 3)
        gt = rt(rotation(rng, 20.0) @ R, 0.2, rng.normal(0, 0.02, 3) + [0, 0, 1])
        base = box_iou(rt(R, 0.2, [0, 0, 1]), size, gt, size, True)
        spun = box_iou(rt(R @ _ry(18.0 * rng.integers(1, 20)), 0.2, [0, 0, 1]), size, gt, size, True)
        assert spun == pytest.approx(base, abs=1e-9)


# ------------------------------------------------------------------------------------------ scale
def test_rt_scale_and_normalize_rt():
    rng = np.random.default_rng(4)
    R = rotation(rng)
    a = rt(R, 0.25, [0.1, -0.2, 0.8])
    assert rt_scale(a) == pytest.approx(0.25, abs=1e-15)
    n = normalize_rt(a)
    np.testing.assert_allclose(n[:3, :3], R, atol=1e-14)
    np.testing.assert_allclose(n[:3, 3], [0.4, -0.8, 3.2], atol=1e-14)
    np.testing.assert_array_equal(n[3], [0, 0, 0, 1])
    np.testing.assert_allclose(normalize_rt(n), n, atol=1e-15)  # idempotent up to rounding
    batch = np.stack([a, rt(R, 2.0, [0, 0, 1])])
    np.testing.assert_allclose(rt_scale(batch), [0.25, 2.0], atol=1e-14)
    assert normalize_rt(batch).shape == (2, 4, 4)
    np.testing.assert_array_equal(a, rt(R, 0.25, [0.1, -0.2, 0.8]))  # the input is not modified


def test_normalised_iou_forgives_a_consistent_scale_and_depth_error():
    # t and s off by the same factor: NIoU 1, metric IoU much lower (the point of the scale-agnostic metrics)
    gt = rt(np.eye(3), 0.2, [0.05, 0.0, 1.0])
    pred = rt(np.eye(3), 0.2 * 1.3, np.array([0.05, 0.0, 1.0]) * 1.3)
    size = [0.6, 0.5, 0.6]
    assert box_iou(normalize_rt(pred), size, normalize_rt(gt), size) == pytest.approx(1.0, abs=1e-12)
    assert box_iou(pred, size, gt, size) < 0.5
    assert shift_error(normalize_rt(pred), normalize_rt(gt)) == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------------------------------ rotation
def test_rotation_error_known_answers():
    gt = rt(np.eye(3), 0.3, [0, 0, 1])  # the scale is divided out
    about_y = rt(_ry(90.0), 0.2, [0, 0, 1])
    about_x = rt(_rx(30.0), 0.2, [0, 0, 1])
    assert rotation_error_deg(about_y, gt, clip=True) == pytest.approx(90.0, abs=1e-9)
    assert rotation_error_deg(about_y, gt, "y", clip=True) == pytest.approx(0.0, abs=1e-6)
    assert rotation_error_deg(about_x, gt, "y") == pytest.approx(30.0, abs=1e-9)
    flipped = rt(_ry(170.0), 0.2, [0, 0, 1])
    assert rotation_error_deg(flipped, gt) == pytest.approx(170.0, abs=1e-9)
    assert rotation_error_deg(flipped, gt, "flip") == pytest.approx(10.0, abs=1e-9)
    got = rotation_error_deg(np.stack([about_y, about_x]), gt, ["none", "y"])
    np.testing.assert_allclose(got, [90.0, 30.0], atol=1e-9)


def test_rotation_error_nan_quirk_follows_the_official_formula():
    # Q6 / L1: for bit-identical RTs the unclipped arccos is NaN for a good share of rotations; the
    # pattern must be the official code's (scalar numpy, R1 @ R2.T), and clip=True gives 0 instead.
    rng = np.random.default_rng(5)
    rts = np.array([rt(rotation(rng), rng.uniform(0.1, 0.3), [0, 0, 1]) for _ in range(200)])
    got = rotation_error_deg(rts, rts)
    got_y = rotation_error_deg(rts, rts, "y")

    def official(a, b, y):
        R1 = a[:3, :3] / np.cbrt(np.linalg.det(a[:3, :3]))
        R2 = b[:3, :3] / np.cbrt(np.linalg.det(b[:3, :3]))
        with np.errstate(invalid="ignore"):
            if y:
                y1, y2 = R1 @ np.array([0, 1, 0]), R2 @ np.array([0, 1, 0])
                return np.arccos(y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2))) * (180 / np.pi)
            return np.arccos((np.trace(R1 @ R2.transpose()) - 1) / 2) * (180 / np.pi)

    ref = np.array([official(a, a, False) for a in rts])
    ref_y = np.array([official(a, a, True) for a in rts])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_array_equal(np.isnan(got_y), np.isnan(ref_y))
    assert 0.02 < np.isnan(got).mean() < 0.6
    finite = ~np.isnan(got)
    np.testing.assert_allclose(got[finite], ref[finite], atol=1e-12)
    clipped = rotation_error_deg(rts, rts, clip=True)
    assert not np.isnan(clipped).any() and clipped.max() < 1e-5


def test_rotation_error_is_invariant_to_y_spin_for_symmetric_mode():
    rng = np.random.default_rng(6)
    for _ in range(10):
        R = rotation(rng)
        gt = rt(rotation(rng, 30.0) @ R, 0.2, [0, 0, 1])
        a = rotation_error_deg(rt(R, 0.2, [0, 0, 1]), gt, "y")
        b = rotation_error_deg(rt(R @ _ry(rng.uniform(0, 360)), 0.2, [0, 0, 1]), gt, "y")
        assert b == pytest.approx(a, abs=1e-6)


def test_shift_error_is_centimetres_for_metric_rts():
    a = rt(np.eye(3), 0.2, [0.03, 0.04, 1.0])
    b = rt(np.eye(3), 0.5, [0.0, 0.0, 1.0])
    assert shift_error(a, b) == pytest.approx(5.0, abs=1e-12)
    # normalised: 100 * ||t_p / s_p - t_g / s_g||, each by its own scale (Q11)
    expected = 100 * np.linalg.norm(np.array([0.03, 0.04, 1.0]) / 0.2 - np.array([0.0, 0.0, 1.0]) / 0.5)
    assert shift_error(normalize_rt(a), normalize_rt(b)) == pytest.approx(expected, abs=1e-10)


# ------------------------------------------------------------------------------------------ AP
def _ap_reference(flags: np.ndarray, n_gt: int) -> float:
    """METRICS.md §5.1 'equivalently': (1/n_gt) * sum over TPs of the max precision from there on."""
    if len(flags) == 0:
        return 0.0
    prec = np.cumsum(flags) / np.arange(1, len(flags) + 1)
    return float(sum(prec[k:].max() for k in np.flatnonzero(flags)) / n_gt)


def test_average_precision_known_answers():
    assert average_precision([True, False, True], 2) == pytest.approx(5 / 6, abs=1e-7)
    assert average_precision([True, True], 2) == 1.0
    assert average_precision([False, False], 3) == 0.0
    assert average_precision(np.zeros(0, bool), 3) == 0.0  # no predictions
    assert average_precision(np.zeros(0, bool), 0) == 0.0  # nothing at all
    assert math.isnan(average_precision([False], 0))  # predictions without gts: 0/0 recall (Q12)
    # only the order matters: the same flags later in the list cost precision
    assert average_precision([False, True], 1) == pytest.approx(0.5, abs=1e-7)


def test_average_precision_matches_reference_formula():
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(1, 40))
        flags = rng.random(n) < rng.uniform(0.1, 0.9)
        n_gt = int(flags.sum() + rng.integers(0, 5)) or 1
        assert average_precision(flags, n_gt) == pytest.approx(_ap_reference(flags, n_gt), abs=1e-6)


def test_average_precision_columns_are_independent():
    rng = np.random.default_rng(8)
    flags = rng.random((30, 4)) < 0.5
    got = average_precision(flags, 20)
    assert got.shape == (4,)
    np.testing.assert_allclose(got, [average_precision(flags[:, k], 20) for k in range(4)], atol=1e-15)


# ------------------------------------------------------------------------------------------ errors
def test_primitive_errors_name_the_argument():
    eye = np.eye(4)
    with pytest.raises(InputError, match="pred_RT"):
        box_iou(np.eye(3), [1, 1, 1], eye, [1, 1, 1])
    with pytest.raises(InputError, match="gt_size"):
        box_iou(eye, [1, 1, 1], eye, [1, 1])
    with pytest.raises(InputError, match="pred_size must have 2 rows"):
        box_iou(np.stack([eye, eye]), np.ones((3, 3)), eye, [1, 1, 1])
    with pytest.raises(InputError, match="symmetric"):
        box_iou(eye, [1, 1, 1], eye, [1, 1, 1], symmetric=1)
    with pytest.raises(InputError, match="pred_RT and gt_RT"):
        shift_error(np.stack([eye, eye]), np.stack([eye, eye, eye]))
    with pytest.raises(InputError, match="symmetry"):
        rotation_error_deg(eye, eye, "z")
    with pytest.raises(InputError, match="RT"):
        rt_scale("identity")
    with pytest.raises(InputError, match="tp_flags"):
        average_precision([1, 0, 1], 2)
    with pytest.raises(InputError, match="num_gt"):
        average_precision([True], -1)
