"""What the real-photo SSD says about a 3D detection's box (lightproto.verification; numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.verification import OIDV4_LABELS, SSD_CLASSES, box_evidence, pairwise_box_iou


def test_pairwise_iou_matches_a_loop():
    rng = np.random.default_rng(1)
    a = np.sort(rng.uniform(0, 10, (7, 2, 2)), axis=1).transpose(0, 2, 1).reshape(7, 4)[:, [0, 2, 1, 3]]
    b = np.sort(rng.uniform(0, 10, (5, 2, 2)), axis=1).transpose(0, 2, 1).reshape(5, 4)[:, [0, 2, 1, 3]]
    got = pairwise_box_iou(a, b)
    for i in range(7):
        for j in range(5):
            iw = max(0.0, min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]))
            ih = max(0.0, min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]))
            union = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1]) + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - iw * ih
            assert got[i, j] == pytest.approx(iw * ih / union)
    assert pairwise_box_iou(np.zeros((1, 4)), np.zeros((1, 4)))[0, 0] == 0.0


def test_box_evidence_reads_own_other_and_foreign_classes():
    boxes = np.array([[0.0, 0, 10, 10], [0.0, 0, 10, 10], [0.0, 0, 10, 10], [40.0, 40, 50, 50]])
    probs = np.zeros((4, 24))
    probs[0, OIDV4_LABELS.index("Mug")] = 0.3
    probs[1, OIDV4_LABELS.index("Coffee cup")] = 0.7
    probs[2, OIDV4_LABELS.index("Person")] = 0.4
    probs[3, OIDV4_LABELS.index("Laptop")] = 0.9  # elsewhere: does not count
    det = np.array([[0.0, 0, 10, 10]] * 3 + [[100.0, 100, 110, 110]])
    e = box_evidence(det, boxes, probs, ["mug", "laptop", "bowl", "mug"])
    assert np.allclose(e, [[0.7, 0.0, 0.4], [0.0, 0.7, 0.4], [0.0, 0.7, 0.4], [0.0, 0.0, 0.0]])
    # min_iou: a box of IoU 0.5 counts at 0.5 and not above
    half = np.array([[0.0, 0, 20, 10]])
    assert box_evidence(half, boxes, probs, ["mug"], min_iou=0.5)[0, 0] == pytest.approx(0.7)
    assert box_evidence(half, boxes, probs, ["mug"], min_iou=0.51)[0, 0] == 0.0
    assert box_evidence(np.zeros((0, 4)), boxes, probs, []).shape == (0, 3)
    with pytest.raises(InputError):
        box_evidence(det, boxes, probs[:, :5], ["mug"] * 4)
    with pytest.raises(InputError):
        box_evidence(det, boxes, probs, ["mug"])
    assert set(SSD_CLASSES) == {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    assert all(n in OIDV4_LABELS for names in SSD_CLASSES.values() for n in names)


