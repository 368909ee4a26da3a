"""The detector with calibrated scores: the map applied, min_score, model files, evaluation, the CLI."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lightproto.calibration import ScoreCalibration
from lightproto.data import NOCSDataset
from lightproto.detector import Detector
from lightproto.errors import ModelError

DEMO = Path(__file__).resolve().parents[1] / "examples" / "data" / "synthnocs"


@pytest.fixture(scope="module")
def raw_detector() -> Detector:
    # Raw scores, no threshold, no cross-category suppression: calibrated scores may reorder
    # detections across categories, so only with it off are the raw and calibrated sets the same.
    return Detector.load("default", cross_category_iou=None, calibrated_scores=False, min_score=0.0)


@pytest.fixture(scope="module")
def sample():
    return NOCSDataset(DEMO, split="demo")[3]


def _calibration(categories) -> ScoreCalibration:
    offsets = tuple(0.3 * i - 0.6 for i in range(len(categories)))
    return ScoreCalibration(categories, weights=(1.2, 0.4), category_offsets=offsets, intercept=-1.5)


def _key(d):
    return (d.category, d.num_inliers, tuple(np.round(d.translation, 6)))


def test_calibrated_scores_are_the_map_of_the_raw_ones(raw_detector, sample):
    cal = _calibration(raw_detector.categories)
    options = dataclasses.replace(raw_detector.options, calibrated_scores=True)
    calibrated = Detector(raw_detector.backend, raw_detector.bank, options, score_calibration=cal)
    raw = raw_detector(sample.image, sample.camera)
    out = calibrated(sample.image, sample.camera)
    assert raw and sorted(map(_key, raw)) == sorted(map(_key, out))
    expected = {_key(d): cal.probability(d.score, d.num_inliers, d.category) for d in raw}
    for d in out:
        assert d.score == pytest.approx(expected[_key(d)], rel=1e-9)
    assert [d.score for d in out] == sorted((d.score for d in out), reverse=True)
    # switched off, the same detector reports the raw scores
    off = calibrated.with_options(calibrated_scores=False)(sample.image, sample.camera)
    assert sorted((_key(d), d.score) for d in off) == sorted((_key(d), d.score) for d in raw)


def test_min_score_drops_exactly_the_detections_below_it(raw_detector, sample):
    dets = raw_detector(sample.image, sample.camera)
    scores = sorted(d.score for d in dets)
    cut = 0.5 * (scores[len(scores) // 2] + scores[len(scores) // 2 - 1])  # between two scores
    kept = raw_detector.with_options(min_score=cut)(sample.image, sample.camera)
    assert sorted(map(_key, kept)) == sorted(_key(d) for d in dets if d.score >= cut)
    assert 0 < len(kept) < len(dets)


def test_model_file_carries_the_calibration_and_min_score(tmp_path):
    from lightproto.detector import DEFAULT_MODEL
    from lightproto.modelfile import load_model_file, save_model_file

    mf = load_model_file(DEFAULT_MODEL)
    cal = _calibration(Detector.load("default").categories)
    mf.meta["score_calibration"] = cal.to_dict()
    mf.inference["min_score"] = 0.3
    path = tmp_path / "calibrated.pt"
    save_model_file(path, mf)
    det = Detector.load(path)
    assert det.score_calibration == cal
    assert det.options.min_score == 0.3
    assert det.with_options(max_instances=2).score_calibration == cal
    mf.meta["score_calibration"] = {"format": 1, "categories": ["mug"]}
    save_model_file(path, mf)
    with pytest.raises(ModelError, match="score_calibration"):
        Detector.load(path)


def test_uncalibrated_models_keep_every_detection_by_default(model_path):
    det = Detector.load(model_path)
    assert det.score_calibration is None and det.options.min_score == 0.0


def test_the_shipped_default_is_calibrated_and_drops_what_is_probably_wrong(sample):
    det = Detector.load("default")
    assert det.score_calibration is not None and det.options.min_score == 0.5
    assert det.score_calibration.meta["object_free_images"] > 0  # calibrated with object-free images
    dets = det(sample.image, sample.camera)
    assert dets and all(0.5 <= d.score < 1.0 for d in dets)
    everything = det.with_options(min_score=0.0)(sample.image, sample.camera)
    assert len(everything) > len(dets)


@pytest.mark.parametrize(("name", "backend", "finetuned", "boxes"), [
    ("default", "mobilenet", 8, "oidv4"),
    ("conv", "conv", None, None),
    ("mobilenet", "mobilenet", 0, None),
    ("mobilenet-finetuned", "mobilenet", 8, None),
])
def test_the_shipped_models_load_by_name_and_detect(sample, name, backend, finetuned, boxes):
    from lightproto.detector.model import SHIPPED_MODELS, model_path

    assert model_path(name) == SHIPPED_MODELS[name] and model_path(name).is_file()
    det = Detector.load(name)
    assert det.backend.name == backend and det.options.box_detector == boxes
    if backend == "mobilenet":
        assert det.backend.config["trunk_weights"] == "oidv4"
        assert det.backend.config["finetune_blocks"] == finetuned
        # the SSD goes on from the frozen entries: all of them up to the one it reads inside (14)
        fm = det.features(sample.image)
        assert fm.trunk is not None and fm.trunk.entries == min(19 - finetuned, 14)
        from lightproto.features.ssd import shipped_detector
        from lightproto.verification import ssd_detections

        shared = det.with_options(box_detector="oidv4").boxes_2d(sample.image, fm)
        raw = shipped_detector().from_trunk(fm.trunk, sample.image.shape[:2])
        direct = ssd_detections(raw.boxes, raw.probabilities, None, 0.5)
        assert shared.categories == direct.categories and np.allclose(shared.boxes, direct.boxes)
    else:
        assert det.features(sample.image).trunk is None
    assert det.score_calibration is not None and det.options.min_score == 0.5
    assert det.categories == Detector.load("default").categories
    everything = det.with_options(min_score=0.0)(sample.image, sample.camera)
    assert everything and all(0.0 < d.score < 1.0 for d in everything)


def test_evaluation_ignores_min_score(raw_detector):
    from lightproto.evaluation import predict_records

    ds = NOCSDataset(DEMO, split="demo")
    strict = raw_detector.with_options(min_score=0.99)
    a = predict_records(raw_detector, ds, limit=2, progress=False)
    b = predict_records(strict, ds, limit=2, progress=False)
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra["pred_scores"], rb["pred_scores"])
        assert len(ra["pred_scores"]) > 0


def test_calibration_steps_ignore_min_score():
    """t2 and the 9D choice rank every candidate, as AP does: a calibrated file's min_score must not filter them.

    Exact equality holds because both runs do the same computation in one process.
    """
    from lightproto.evaluation import calibrate_refinement, calibrate_similarity

    ds = NOCSDataset(DEMO, split="demo")
    det = Detector.load("default", min_score=0.0)
    strict = det.with_options(min_score=0.99)  # would drop every detection of the demo images
    _, table = calibrate_similarity(det, ds, thresholds=(0.5,), limit=4, progress=False)
    assert table[0.5]["NIoU25"] > 0.0
    assert calibrate_similarity(strict, ds, thresholds=(0.5,), limit=4, progress=False)[1] == table
    refined, rtable = calibrate_refinement(det, ds, limit=4, progress=False)
    assert any(row["9d"] > 0.0 or row["6d"] > 0.0 for row in rtable.values())
    assert calibrate_refinement(strict, ds, limit=4, progress=False) == (refined, rtable)


def test_score_evidence_labels_and_counts(raw_detector):
    from lightproto.calibration import label_detections
    from lightproto.data.results import record_from_sample
    from lightproto.evaluation import collect_score_evidence, detections_to_record

    ds = NOCSDataset(DEMO, split="demo")
    ev = collect_score_evidence(raw_detector, [ds], limit=2, progress=False)
    assert ev.num_images == 2 and ev.num_object_free == 0
    assert len(ev.raw_scores) == len(ev.num_inliers) == len(ev.categories) == len(ev.right) == len(ev.image_ids)
    # the same labels as labelling the records by hand
    for k in range(2):
        dets = raw_detector(ds[k].image, ds[k].camera)
        rec = record_from_sample(ds[k])
        rec.update(detections_to_record(dets))
        np.testing.assert_array_equal(ev.right[ev.image_ids == k], label_detections(rec, raw_detector.categories))


def test_score_evidence_with_a_verifier_lines_up_with_the_detections(raw_detector):
    """The verifier's evidence has one row per detection, equal to box_evidence of that image's detections."""
    from lightproto.detector.core import detection_boxes_2d
    from lightproto.evaluation import collect_score_evidence
    from lightproto.features.ssd import SSD_HEAD_FILE, shipped_detector
    from lightproto.verification import box_evidence

    if not SSD_HEAD_FILE.is_file():
        pytest.skip("the shipped SSD head is not present")
    ds = NOCSDataset(DEMO, split="demo")
    ssd = shipped_detector()
    ev = collect_score_evidence(raw_detector, [ds], limit=2, progress=False, verifier=ssd)
    plain = collect_score_evidence(raw_detector, [ds], limit=2, progress=False)
    assert plain.evidence is None
    assert ev.evidence is not None and ev.evidence.shape == (len(ev.right), 3)
    assert np.all((ev.evidence >= 0) & (ev.evidence <= 1))
    np.testing.assert_array_equal(ev.raw_scores, plain.raw_scores)
    dets = raw_detector.with_options(calibrated_scores=False, min_score=0.0)(ds[0].image, ds[0].camera)
    seen = ssd(ds[0].image)
    want = box_evidence(detection_boxes_2d(dets, ds[0].camera), seen.boxes, seen.probabilities,
                        [d.category for d in dets])
    np.testing.assert_allclose(ev.evidence[ev.image_ids == 0], want, atol=1e-6)


@pytest.mark.slow
def test_calibrate_command_fits_scores_and_sets_min_score(tmp_path, capsys):
    from lightproto.cli import main

    out, png = tmp_path / "cal.pt", tmp_path / "reliability.png"
    rc = main(["calibrate", "--model", "default", "--score-data", f"{DEMO}::demo", "--score-images", "4",
               "--min-score", "0.4", "--reliability", str(png), "--out", str(out), "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "score calibration: 4 images (0 object-free)" in printed and "min_score 0.40" in printed
    det = Detector.load(out)
    assert det.score_calibration is not None and det.options.min_score == 0.4
    assert det.score_calibration.meta["images"] == 4
    assert png.stat().st_size > 1000
    import cv2

    assert cv2.imread(str(png)).shape[2] == 3
    # every reported score is a probability at or above min_score
    s = NOCSDataset(DEMO, split="demo")[3]
    assert all(0.4 <= d.score < 1.0 for d in det(s.image, s.camera))


def test_options_validate_min_score():
    from lightproto.detector import DetectorOptions
    from lightproto.errors import InputError

    with pytest.raises(InputError, match="min_score"):
        DetectorOptions(min_score=1.5)
    with pytest.raises(InputError, match="calibrated_scores"):
        DetectorOptions(calibrated_scores="yes")
    assert dataclasses.replace(DetectorOptions(), min_score=0.2).min_score == 0.2


def test_the_command_line_names_every_shipped_model():
    from lightproto.commands import SHIPPED_MODEL_NAMES
    from lightproto.detector.model import SHIPPED_MODELS

    assert SHIPPED_MODEL_NAMES == tuple(SHIPPED_MODELS)


def test_notice_lists_every_shipped_file_with_third_party_weights_by_its_sha256():
    """lightproto/models/NOTICE.md names each file built on MediaPipe's weights with its current sha256.

    Every shipped ``.pt`` but ``conv.pt`` (trained from scratch, no third-party weights) holds the
    MediaPipe trunk or head, so a retrained or recalibrated model file must update its row.
    """
    import hashlib
    import re

    from lightproto.detector.model import DEFAULT_MODEL

    models = DEFAULT_MODEL.parent
    rows = dict(re.findall(r"^\| `([\w.-]+\.pt)`[^|]* \| `([0-9a-f]{64})` \|$", (models / "NOTICE.md").read_text(),
                           flags=re.MULTILINE))
    shipped = {p.name for p in models.glob("*.pt")} - {"conv.pt"}
    assert shipped and set(rows) == shipped
    for name, digest in rows.items():
        assert hashlib.sha256((models / name).read_bytes()).hexdigest() == digest, name
