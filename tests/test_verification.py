"""What the real-photo SSD says about a 3D detection's box (lightproto.verification; numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.verification import (
    OIDV4_LABELS,
    SSD_CLASSES,
    box_evidence,
    ssd_detections,
)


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




def _probs(rows: list[dict[str, float]]) -> np.ndarray:
    p = np.zeros((len(rows), len(OIDV4_LABELS)), np.float32)
    for i, row in enumerate(rows):
        for label, value in row.items():
            p[i, OIDV4_LABELS.index(label)] = value
    return p


def test_ssd_detections_best_class_threshold_and_suppression():
    boxes = np.array([
        [0.0, 0.0, 10.0, 10.0],    # Mug 0.8: kept
        [1.0, 0.0, 10.0, 10.0],    # Coffee cup 0.7 over the first (IoU 0.9): suppressed, whatever its class
        [0.0, 0.0, 10.0, 10.0],    # Laptop 0.6 on the same box as a better Person: a person, not a laptop
        [80.0, 80.0, 90.0, 90.0],  # Camera 0.45: under the threshold
        [50.0, 50.0, 60.0, 60.0],  # Bottle 0.55, Person 0.5: a bottle
        [100.0, 0.0, 110.0, 10.0], # Cat 0.9: none of ours
        [6.0, 0.0, 16.0, 10.0],    # Coffee cup 0.65, IoU 0.25 with the first: kept
    ])  # fmt: skip
    probs = _probs([
        {"Mug": 0.8, "Coffee cup": 0.3}, {"Coffee cup": 0.7}, {"Laptop": 0.6, "Person": 0.9}, {"Camera": 0.45},
        {"Bottle": 0.55, "Person": 0.5}, {"Cat": 0.9}, {"Coffee cup": 0.65},
    ])  # fmt: skip
    out = ssd_detections(boxes, probs)
    assert out.categories == ("mug", "mug", "bottle") and len(out) == 3
    np.testing.assert_allclose(out.scores, [0.8, 0.65, 0.55], atol=1e-6)
    np.testing.assert_allclose(out.boxes, boxes[[0, 6, 4]])
    assert ssd_detections(boxes, probs, categories=["bottle", "bowl"]).categories == ("bottle",)
    assert ssd_detections(boxes, probs, min_score=0.4).categories == ("mug", "mug", "bottle", "camera")
    assert len(ssd_detections(boxes, probs, nms_iou=0.95)) == 4  # the Coffee cup 0.7 is no longer suppressed
    assert len(ssd_detections(np.zeros((0, 4)), np.zeros((0, len(OIDV4_LABELS))))) == 0


def test_ssd_detections_rejects_bad_input():
    with pytest.raises(InputError, match="probabilities"):
        ssd_detections(np.zeros((2, 4)), np.zeros((2, 5)))
    with pytest.raises(InputError, match="categories"):
        ssd_detections(np.zeros((1, 4)), np.zeros((1, len(OIDV4_LABELS))), categories=["spoon"])
    with pytest.raises(InputError, match="min_score"):
        ssd_detections(np.zeros((1, 4)), np.zeros((1, len(OIDV4_LABELS))), min_score=1.5)
