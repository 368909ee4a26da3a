"""lightproto.solvers.suppress: the one home of duplicate suppression, and its old names."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto import InputError
from lightproto.solvers import suppress
from lightproto.solvers.suppress import box_iou_2d, suppress_duplicate_translations, suppress_overlapping_boxes_2d


def test_old_names_are_the_new_functions():
    import lightproto.detector as detector
    import lightproto.solvers as solvers
    import lightproto.solvers.instances as instances

    assert solvers.suppress_duplicates is instances.suppress_duplicates is suppress_duplicate_translations
    assert detector.box_iou is box_iou_2d and detector.suppress_across_categories is suppress_overlapping_boxes_2d
    assert set(suppress.__all__) <= set(solvers.__all__)


def test_suppress_duplicate_translations_against_brute_force():
    rng = np.random.default_rng(5)
    t = rng.uniform(0.0, 1.0, (40, 3))
    scores = rng.integers(0, 6, 40).astype(float)  # many ties: the earlier pose goes first
    kept = suppress_duplicate_translations(t, scores, 0.3)
    order = sorted(range(40), key=lambda i: (-scores[i], i))
    expected: list[int] = []
    for i in order:
        if all(np.linalg.norm(t[i] - t[j]) >= 0.3 for j in expected):
            expected.append(i)
    assert kept == expected
    assert suppress_duplicate_translations(t, scores, 0.0) == order  # nothing is closer than 0
    assert suppress_duplicate_translations(np.zeros((0, 3)), []) == []


def test_suppress_duplicate_translations_validates():
    with pytest.raises(InputError, match="scores must have 2 entries"):
        suppress_duplicate_translations(np.zeros((2, 3)), [1.0])
    with pytest.raises(InputError, match="min_distance"):
        suppress_duplicate_translations(np.zeros((2, 3)), [1.0, 2.0], -1.0)


def test_box_iou_2d_matches_a_loop():
    rng = np.random.default_rng(1)
    a = np.sort(rng.uniform(0, 10, (7, 2, 2)), axis=1).transpose(0, 2, 1).reshape(7, 4)[:, [0, 2, 1, 3]]
    b = np.sort(rng.uniform(0, 10, (5, 2, 2)), axis=1).transpose(0, 2, 1).reshape(5, 4)[:, [0, 2, 1, 3]]
    got = box_iou_2d(a, b)
    for i in range(7):
        for j in range(5):
            iw = max(0.0, min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]))
            ih = max(0.0, min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]))
            union = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1]) + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - iw * ih
            assert got[i, j] == pytest.approx(iw * ih / union)
    assert box_iou_2d(np.zeros((1, 4)), np.zeros((1, 4)))[0, 0] == 0.0


def test_box_iou_2d_is_symmetric_and_one_on_itself():
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 50, (12, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.5, 20, (12, 2))], axis=1)
    iou = box_iou_2d(boxes, boxes)
    np.testing.assert_allclose(iou, iou.T, atol=1e-15)
    np.testing.assert_allclose(np.diag(iou), 1.0, atol=1e-15)
    assert box_iou_2d(np.zeros((1, 4)), np.zeros((1, 4))).tolist() == [[0.0]]  # two empty boxes
