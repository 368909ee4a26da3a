"""Calibrated scores: the map, its fit, the right/wrong labels and the reliability table."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.calibration import (
    ScoreCalibration,
    calibration_features,
    expected_calibration_error,
    fit_score_calibration,
    label_detections,
    reliability_table,
)
from lightproto.errors import InputError, ModelError

CATS = ("bottle", "bowl", "camera", "can", "laptop", "mug")


def test_features_known_answer():
    x = calibration_features([0.5, 0.8], [1, np.e**2])
    np.testing.assert_allclose(x, [[0.0, 0.0], [np.log(4.0), 2.0]], atol=1e-12)


def test_features_keep_zero_and_one_finite():
    assert np.isfinite(calibration_features([0.0, 1.0], [0, 5])).all()


def test_probability_is_the_logistic_of_the_linear_map():
    cal = ScoreCalibration(CATS, weights=(1.5, 0.25), category_offsets=(0, 0, 0, 0, 0, -1.0), intercept=0.3)
    z = 1.5 * np.log(0.3 / 0.7) + 0.25 * np.log(50) - 1.0 + 0.3
    assert cal.probability(0.3, 50, "mug") == pytest.approx(1 / (1 + np.exp(-z)), rel=1e-12)
    # an unknown category gets offset 0
    z0 = z + 1.0
    assert cal.probability(0.3, 50, "chair") == pytest.approx(1 / (1 + np.exp(-z0)), rel=1e-12)


def test_probability_is_monotone_in_the_raw_score():
    cal = ScoreCalibration(CATS, weights=(2.0, 0.1), category_offsets=(0,) * 6, intercept=-1.0)
    p = cal.probabilities(np.linspace(0, 1, 50), np.full(50, 40), ["can"] * 50)
    assert (np.diff(p) >= 0).all() and 0 < p.min() and p.max() < 1


def test_dict_round_trip_and_malformed_dicts():
    cal = ScoreCalibration(CATS, (1.0, 2.0), (0.1, 0.2, 0.3, 0.4, 0.5, 0.6), -3.0, min_score=0.4,
                           meta={"images": 10})
    back = ScoreCalibration.from_dict(cal.to_dict())
    assert back == cal
    with pytest.raises(ModelError):
        ScoreCalibration.from_dict({"format": 99})
    d = cal.to_dict()
    d["category_offsets"] = [0.0]
    with pytest.raises(ModelError):
        ScoreCalibration.from_dict(d)


def test_invalid_parameters_are_refused():
    with pytest.raises(InputError):
        ScoreCalibration(CATS, (1.0,), (0,) * 6, 0.0)
    with pytest.raises(InputError):
        ScoreCalibration(CATS, (1.0, float("nan")), (0,) * 6, 0.0)
    with pytest.raises(InputError):
        ScoreCalibration(CATS, (1.0, 1.0), (0,) * 6, 0.0, min_score=1.5)


def test_fit_recovers_a_known_logistic_model():
    rng = np.random.default_rng(0)
    n = 20000
    raw = rng.uniform(0.01, 0.99, n)
    inl = rng.integers(10, 400, n)
    cats = rng.choice(CATS, n)
    truth = ScoreCalibration(CATS, (1.2, 0.5), (0.4, 0.0, -0.6, 0.2, 0.0, -0.4), -2.0)
    p = truth.probabilities(raw, inl, list(cats))
    right = rng.uniform(size=n) < p
    fit = fit_score_calibration(raw, inl, list(cats), right, CATS, regularization=100.0)
    q = fit.probabilities(raw, inl, list(cats))
    assert np.abs(q - p).max() < 0.05  # 20000 draws: the fitted map is close to the true one
    assert fit.weights[0] == pytest.approx(1.2, abs=0.1)


def test_fit_needs_both_outcomes():
    with pytest.raises(InputError, match="at least 2 right"):
        fit_score_calibration([0.5, 0.6, 0.7], [10, 10, 10], ["mug"] * 3, [False, False, False], CATS)


def _rt(t, s=0.2):
    rt = np.eye(4)
    rt[:3, :3] *= s
    rt[:3, 3] = t
    return rt


def _record(pred_ids, pred_ts, pred_scores, gt_ids=(6,), gt_ts=((0.0, 0.0, 1.0),)):
    n = len(pred_ids)
    return {
        "gt_class_ids": np.array(gt_ids),
        "gt_RTs": np.array([_rt(t) for t in gt_ts]),
        "gt_scales": np.full((len(gt_ids), 3), 0.577),
        "gt_handle_visibility": np.ones(len(gt_ids), int),
        "pred_class_ids": np.array(pred_ids, dtype=int),
        "pred_RTs": np.array([_rt(t) for t in pred_ts]).reshape(n, 4, 4),
        "pred_scales": np.full((n, 3), 0.577),
        "pred_scores": np.array(pred_scores, dtype=float),
    }


def test_labels_category_overlap_and_duplicates():
    rec = _record(
        pred_ids=[6, 6, 2, 6],
        pred_ts=[(0, 0, 1), (0.001, 0, 1), (0, 0, 1), (0.5, 0, 1)],
        pred_scores=[0.5, 0.9, 0.99, 0.1],
    )
    # best mug first (0.9) claims the mug; the 0.5 copy is a duplicate; the bowl is the wrong
    # category; the far mug does not overlap
    np.testing.assert_array_equal(label_detections(rec, CATS), [False, True, False, False])


def test_labels_without_ground_truth_are_all_wrong():
    rec = _record([6], [(0, 0, 1)], [0.9], gt_ids=(), gt_ts=())
    rec["gt_RTs"] = np.zeros((0, 4, 4))
    rec["gt_scales"] = np.zeros((0, 3))
    assert not label_detections(rec, CATS).any()


def test_reliability_table_and_ece():
    rows = reliability_table([0.05, 0.05, 0.95, 0.95], [False, False, True, True], bins=10)
    assert [r["count"] for r in rows] == [2.0, 2.0]
    assert expected_calibration_error([0.05, 0.05, 0.95, 0.95], [False, False, True, True]) == pytest.approx(0.05)
    with pytest.raises(InputError):
        reliability_table([0.5], [True, False])
