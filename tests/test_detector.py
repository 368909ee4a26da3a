"""Detector, evaluation pipeline (oracle and RoI modes) and model loading."""

from __future__ import annotations

import dataclasses
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

from lightproto import Camera, Detection, InputError, ModelError
from lightproto.data import NOCSDataset
from lightproto.data.nocs import REAL275_CAMERA as CAM
from lightproto.detector import Detector, DetectorOptions, resolve_camera
from lightproto.evaluation import detections_to_record, oracle_matches, predict_records
from lightproto.features import build_backend
from lightproto.geometry import rotation_angle_deg, symmetric_rotation_angle_deg
from lightproto.metrics import evaluate
from lightproto.modelfile import save_model_file
from lightproto.prototypes import PrototypeBank
from lightproto.testing.datasets import write_cuboid_dataset
from lightproto.testing.models import write_tiny_model
from lightproto.training import TrainConfig, build_model_file

EXAMPLE_IMAGE = Path(__file__).resolve().parents[1] / "examples/data/synthnocs/demo/00000/0003_color.png"
EXAMPLE_CAMERA = Camera(591.0125, 590.16775, 322.525, 244.11084)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    return write_tiny_model(path, input_size=(128, 160), n_vertices=300, seed=0, meta={"note": "untrained"})


@pytest.fixture(scope="module")
def oracle_model(tmp_path_factory):
    """An (untrained) model whose backend runs at 480x640, stride 4: oracle runs use its 120x160 cell grid."""
    return write_tiny_model(tmp_path_factory.mktemp("oracle_model") / "full.pt", input_size=(480, 640), n_vertices=300)


@pytest.fixture(scope="module")
def cuboid_dataset(tmp_path_factory, tiny_model):
    root = tmp_path_factory.mktemp("scenes")
    bank = Detector.load(tiny_model).bank
    truth = write_cuboid_dataset(root, bank, 3, seed=0, write_camera=False)
    return root, truth


def test_load_and_overrides(tiny_model):
    det = Detector.load(tiny_model, solver="colmap", similarity_threshold=0.9, categories=("mug",))
    assert det.options.solver == "colmap" and det.options.similarity_threshold == 0.9
    assert det.categories == ("bottle", "bowl", "camera", "can", "laptop", "mug")
    with pytest.raises(InputError, match="unknown"):
        Detector.load(tiny_model, not_an_option=1)
    with pytest.raises(InputError, match="categories"):
        Detector.load(tiny_model, categories=("spoon",))
    with pytest.raises(InputError, match="solver"):
        Detector.load(tiny_model, solver="magic")


def test_load_rejects_non_models(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        Detector.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(ModelError):
        Detector.load(bad)


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((64, 64), np.uint8), "grayscale"),
        (np.zeros((64, 64, 4), np.uint8), "alpha"),
        (np.zeros((64, 64, 3), np.float32), "float32"),
        (np.zeros((2, 2, 3), np.uint8), "at least"),
        ([[0, 0, 0]], "numpy array"),
    ],
)
def test_detector_rejects_bad_images(tiny_model, image, match):
    det = Detector.load(tiny_model)
    with pytest.raises(InputError, match=match):
        det(image, CAM)


@pytest.mark.parametrize(
    "camera, match",
    [
        (np.eye(4), r"\(3, 3\)"),
        (np.array([[0.0, 0, 1], [0, 1, 1], [0, 0, 1]]), "positive focal"),
        (np.array([[np.inf, 0, 1], [0, 1, 1], [0, 0, 1]]), "finite"),
        (Camera(500.0, 500.0, 320.0, 240.0, 100, 100), "resized"),
    ],
)
def test_detector_rejects_bad_cameras(tiny_model, camera, match):
    det = Detector.load(tiny_model)
    with pytest.raises(InputError, match=match):
        det(np.zeros((480, 640, 3), np.uint8), camera)


def test_missing_or_corrupt_image_file(tiny_model, tmp_path):
    det = Detector.load(tiny_model)
    with pytest.raises(InputError, match="nope.png"):
        det(str(tmp_path / "nope.png"), CAM)
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(InputError, match="broken.jpg"):
        det(str(broken), CAM)


def test_blank_image_gives_empty_list(tiny_model):
    det = Detector.load(tiny_model)
    blank = np.full((240, 320, 3), 127, np.uint8)
    assert det(blank, CAM.resized(320, 240)) == []
    assert [len(x) for x in det.detect_many([blank, blank], CAM.resized(320, 240))] == [0, 0]


def test_threads_on_one_detector_agree_with_sequential_calls():
    # The shipped model on the shipped example image gives several detections, so the threads are
    # compared on real content, not on two empty lists.
    from lightproto.imageio import read_image

    det = Detector.load("default", min_score=0.0)  # every candidate: more content to compare
    image = read_image(EXAMPLE_IMAGE)
    ref = det(image, EXAMPLE_CAMERA)
    assert len(ref) >= 2
    out: list = []
    errors: list = []

    def run() -> None:
        try:
            out.append(det(image, EXAMPLE_CAMERA))
        except Exception as e:  # recorded: a raising thread must fail the test, not vanish
            errors.append(e)

    threads = [threading.Thread(target=run) for _ in range(3)]
    [th.start() for th in threads]
    [th.join() for th in threads]
    assert errors == [] and len(out) == 3
    for o in out:  # the sequential call's detections (tolerances: BLAS sums may round differently)
        assert [d.category for d in o] == [d.category for d in ref]
        for a, b in zip(o, ref, strict=True):
            np.testing.assert_allclose(a.translation, b.translation, rtol=1e-5, atol=1e-8)
            np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-5)
            assert abs(a.num_inliers - b.num_inliers) <= 1


def test_camera_guess_warns_once_per_process(tiny_model, monkeypatch):
    import lightproto.detector.core as detector_core

    monkeypatch.setattr(detector_core, "_warned_guess", threading.Event())  # as in a fresh process
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cam = resolve_camera(None, 640, 480)
        again = resolve_camera(None, 640, 480)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "no camera given" in messages[0] and "field of view" in messages[0]
    assert cam.width == 640 and cam.height == 480 and cam.fx > 0 and again.fx == cam.fx
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resolve_camera(Camera.from_fov(640, 480, 60.0), 640, 480)
    assert caught == []  # a given camera never warns


def test_oracle_recovers_ground_truth_9d(tiny_model, cuboid_dataset):
    root, truth = cuboid_dataset
    det = Detector.load(tiny_model)
    ds = NOCSDataset(root, camera=CAM)
    for k, sample in enumerate(ds):
        cats, R, t, scales, sizes = truth[k]
        matches = oracle_matches(sample, det.bank, 4, (120, 160))
        dets = det.solve(matches, sample.camera, 4.0)
        assert len(dets) == len(cats)
        for d in dets:
            i = int(np.flatnonzero(cats == d.category_id)[0])
            sym = d.category in ("bottle", "bowl", "can")
            err = (symmetric_rotation_angle_deg if sym else rotation_angle_deg)(d.rotation, R[i])
            assert err < 1.0, (d.category, err)
            np.testing.assert_allclose(d.translation_normalized, t[i] / scales[i],
                                       atol=0.01 * np.linalg.norm(t[i] / scales[i]))
            if not sym:
                np.testing.assert_allclose(d.size_normalized, sizes[i], atol=0.02)
            assert 0.0 <= d.score <= 1.0


def test_refine_points_chooses_the_branch_the_9d_refinement_fits(tiny_model, cuboid_dataset):
    """The instance branch's points are useless here (no cell passes its tests) and the mean branch's exact.

    The oracle's mean-branch points lie on the undeformed prototype, so they cannot give the
    size; its instance-branch points are the exact deformed ones and become the mean branch here.
    """
    root, truth = cuboid_dataset
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    cats, R, _, _, sizes = truth[0]
    det = Detector.load(tiny_model)
    matches = [
        dataclasses.replace(
            m, points3d=m.points3d_instance, points3d_instance=m.points3d_instance[::-1].copy(),
            instance_valid=np.zeros(len(m), dtype=bool),
        )
        for m in oracle_matches(sample, det.bank, 4, (120, 160))
    ]
    paper = det.solve(matches, sample.camera, 4.0)
    assert paper and not any(d.refined for d in paper)  # no valid instance-branch point: the 6D poses stay
    mean = det.with_options(refine_points="mean").solve(matches, sample.camera, 4.0)
    assert len(mean) == len(cats) and all(d.refined for d in mean)
    for d in mean:
        i = int(np.flatnonzero(cats == d.category_id)[0])
        sym = d.category in ("bottle", "bowl", "can")
        assert (symmetric_rotation_angle_deg if sym else rotation_angle_deg)(d.rotation, R[i]) < 1.0
        if not sym:
            np.testing.assert_allclose(d.size_normalized, sizes[i], atol=0.02)


def test_refine_categories_refine_only_those(tiny_model, cuboid_dataset):
    root, truth = cuboid_dataset
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    det = Detector.load(tiny_model, refine_categories=["mug", "laptop"])  # a list, as a model file stores it
    assert det.options.refine_categories == ("mug", "laptop")
    matches = oracle_matches(sample, det.bank, 4, (120, 160))
    every = {d.category: d.refined for d in det.with_options(refine_categories=None).solve(matches, sample.camera, 4.0)}
    some = {d.category: d.refined for d in det.solve(matches, sample.camera, 4.0)}
    assert set(some) == set(every) and all(every.values())
    assert some == {c: c in ("mug", "laptop") for c in every}
    assert not any(d.refined for d in det.with_options(refine_categories=()).solve(matches, sample.camera, 4.0))
    with pytest.raises(InputError, match="refine_categories must be among"):
        Detector.load(tiny_model, refine_categories=("cup",))
    with pytest.raises(InputError, match="refine_categories must be a sequence of names"):
        Detector.load(tiny_model, refine_categories="mug")


def test_oracle_records_score_high_and_roi_modes(oracle_model, cuboid_dataset):
    root, _ = cuboid_dataset
    det = Detector.load(oracle_model)
    ds = NOCSDataset(root, camera=CAM)
    records = predict_records(det, ds, source="oracle", progress=False)
    # The oracle refines every category whatever the model's refine_categories (exact correspondences).
    chosen = det.with_options(refine_categories=(), refine_fixed_aspect=det.categories)
    for a, b in zip(records, predict_records(chosen, ds, source="oracle", progress=False), strict=True):
        np.testing.assert_array_equal(a["pred_scales"], b["pred_scales"])
    per_class = evaluate(records).to_dict()["scale_agnostic"]["per_class"]
    present = {det.categories[c - 1] for r in records for c in r["gt_class_ids"]}
    # Categories absent from the data count as 0 in the official 6-class mean (METRICS.md): check per class.
    for name in present:
        assert per_class[name]["NIoU50"] > 90.0 and per_class[name]["10deg0.5d"] > 90.0, name
    for roi in ("gt-mask", "gt-prototype"):
        recs = predict_records(det, ds, source="oracle", roi=roi, progress=False)
        assert [len(r["pred_class_ids"]) for r in recs] == [len(r["gt_class_ids"]) for r in recs]


def test_detections_to_record_layout():
    d = Detection("mug", 5, 0.8, np.eye(3), np.array([0.0, 0.0, 5.0]), np.array([0.6, 0.64, 0.48]), 0.2)
    rec = detections_to_record([d])
    assert rec["pred_class_ids"].tolist() == [6]
    np.testing.assert_allclose(rec["pred_RTs"][0, :3, :3], 0.2 * np.eye(3))
    np.testing.assert_allclose(rec["pred_RTs"][0, :3, 3], [0, 0, 1.0])
    np.testing.assert_allclose(rec["pred_scales"][0], [0.6, 0.64, 0.48])


def test_detector_options_validate():
    with pytest.raises(InputError, match="fg_threshold"):
        DetectorOptions(fg_threshold=1.5)
    with pytest.raises(InputError, match="min_points"):
        DetectorOptions(min_points=2)
    with pytest.raises(InputError, match="categories"):
        DetectorOptions(categories="mug")


def test_calibrate_similarity_returns_a_candidate_and_table(tiny_model, cuboid_dataset):
    from lightproto.evaluation import calibrate_similarity

    root, _ = cuboid_dataset
    det = Detector.load(tiny_model)
    best, table = calibrate_similarity(det, NOCSDataset(root, camera=CAM), thresholds=(0.5, 0.9), limit=2,
                                       progress=False)
    assert best in (0.5, 0.9) and set(table) == {0.5, 0.9}
    assert set(table[0.5]) == {"NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d"}
    with pytest.raises(InputError, match="thresholds"):
        calibrate_similarity(det, NOCSDataset(root, camera=CAM), thresholds=(), limit=1, progress=False)


def test_calibrate_refinement_returns_a_mode_per_category_and_table(tiny_model, cuboid_dataset):
    from lightproto.evaluation import REFINEMENT_MODES, calibrate_refinement

    root, truth = cuboid_dataset
    det = Detector.load(tiny_model)
    choice, table = calibrate_refinement(det, NOCSDataset(root, camera=CAM), limit=2, progress=False)
    assert set(table) == {det.categories[int(c)] for k in range(2) for c in truth[k][0]}  # the categories present
    assert all(set(row) == set(REFINEMENT_MODES) and all(0.0 <= v <= 100.0 for v in row.values())
               for row in table.values())
    # Each category present gets its best mode (ties to the earlier one); absent ones keep the paper's 9D.
    assert set(choice) == set(det.categories)
    for c, mode in choice.items():
        if c not in table:
            assert mode == "9d"
        else:
            best = max(table[c].values())
            assert table[c][mode] == best and all(table[c][m] < best for m in REFINEMENT_MODES[: REFINEMENT_MODES.index(mode)])
    with pytest.raises(InputError, match="at least one image"):
        calibrate_refinement(det, NOCSDataset(root, camera=CAM), limit=0, progress=False)


def test_refine_fixed_aspect_is_joint_aspect_off_for_those_categories(tiny_model, cuboid_dataset):
    from lightproto.solvers import RefineOptions

    root, _ = cuboid_dataset
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    det = Detector.load(tiny_model)
    matches = oracle_matches(sample, det.bank, 4, (120, 160))

    def poses(d):
        return {x.category: (x.rotation, x.size_normalized) for x in d.solve(matches, sample.camera, 4.0)}

    joint, every = poses(det), poses(det.with_options(refine_fixed_aspect=det.categories))
    off = poses(det.with_options(refine=RefineOptions(joint_aspect=False)))
    assert set(joint) == set(every) == set(off) and len(joint) >= 2
    for c in joint:  # all fixed = joint_aspect off everywhere, exactly (the same computation)
        np.testing.assert_array_equal(every[c][0], off[c][0])
        np.testing.assert_array_equal(every[c][1], off[c][1])
    one = sorted(joint)[0]
    mixed = poses(det.with_options(refine_fixed_aspect=(one,)))
    np.testing.assert_allclose(mixed[one][0], off[one][0], atol=1e-9)
    for c in set(joint) - {one}:
        np.testing.assert_allclose(mixed[c][0], joint[c][0], atol=1e-9)
    assert not np.allclose(joint[one][1], off[one][1], atol=1e-12) or not np.allclose(joint[one][0], off[one][0], atol=1e-12)
    with pytest.raises(InputError, match="refine_fixed_aspect must be among"):
        Detector.load(tiny_model, refine_fixed_aspect=("cup",))


def test_with_options_shares_model_and_validates(tiny_model):
    det = Detector.load(tiny_model)
    other = det.with_options(max_instances=1, similarity_threshold=0.9)
    assert other.backend is det.backend and other.bank is det.bank
    assert other.options.max_instances == 1 and det.options.max_instances == 10
    with pytest.raises(InputError, match="unknown"):
        det.with_options(nope=1)
    with pytest.raises(InputError, match="max_instances"):
        det.with_options(max_instances=0)


def test_cross_category_suppression_keeps_one_label_per_object(tiny_model, cuboid_dataset):
    import dataclasses

    root, truth = cuboid_dataset
    det = Detector.load(tiny_model)
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    matches = oracle_matches(sample, det.bank, 4, (120, 160))
    # The same pixels and prototype points claimed by a second category: one object, two labels.
    first = max(matches, key=len)
    other = next(c for c in range(len(det.categories)) if c not in {m.category_id for m in matches})
    twin = dataclasses.replace(first, category_id=other, scores=first.scores * 0.5)
    both = det.with_options(cross_category_iou=None).solve([*matches, twin], sample.camera, 4.0)
    one = det.solve([*matches, twin], sample.camera, 4.0)
    assert det.options.cross_category_iou == 0.5
    assert len(both) == len(truth[0][0]) + 1 and other in {d.category_id for d in both}
    assert len(one) == len(truth[0][0]) and other not in {d.category_id for d in one}
    with pytest.raises(InputError, match="cross_category_iou"):
        DetectorOptions(cross_category_iou=0.0)


def test_box_iou_2d_matches_a_pixel_count():
    from lightproto.solvers import box_iou_2d as box_iou

    rng = np.random.default_rng(3)
    lo = rng.integers(0, 20, (30, 2))
    boxes = np.concatenate([lo, lo + rng.integers(0, 12, (30, 2))], axis=1).astype(float)
    grid = np.zeros((30, 40, 40), bool)
    for k, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
        grid[k, y0:y1, x0:x1] = True
    inter = np.einsum("ahw,bhw->ab", grid.astype(int), grid.astype(int))
    union = grid.sum((1, 2))[:, None] + grid.sum((1, 2))[None] - inter
    expected = np.divide(inter, union, out=np.zeros(inter.shape), where=union > 0)
    np.testing.assert_allclose(box_iou(boxes, boxes), expected, atol=1e-12)


def test_suppress_overlapping_boxes_2d_threshold_and_validation():
    from lightproto.solvers import suppress_overlapping_boxes_2d as suppress_across_categories

    # IoU of [0, 10] x [0, 10] with [x, 10+x] x [0, 10]: (10 - x) / (10 + x); 0.5 at x = 10/3.
    for x, kept in ((3.2, [0]), (3.5, [0, 1])):
        assert suppress_across_categories(np.array([[0, 0, 10, 10], [x, 0, 10 + x, 10]], float), [0, 1], 0.5) == kept
    # A dropped box no longer suppresses others: 2 overlaps 1 (dropped by 0) but not 0.
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [4, 0, 14, 10]], float)
    assert suppress_across_categories(boxes, [0, 1, 2], 0.5) == [0, 2]
    with pytest.raises(InputError, match=r"\(N, 4\)"):
        suppress_across_categories(np.zeros((2, 3)), [0, 1], 0.5)
    with pytest.raises(InputError, match="x0 <= x1"):
        suppress_across_categories(np.array([[5.0, 0, 1, 1]]), [0], 0.5)
    with pytest.raises(InputError, match="category_ids"):
        suppress_across_categories(np.zeros((2, 4)), [0], 0.5)


def test_model_file_keeps_a_none_that_differs_from_the_default(tmp_path):
    backend = build_backend("conv", {"preset": "tiny", "input_size": [64, 96]})
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, n_vertices=100)
    config = TrainConfig(data=("unused",), inference={"cross_category_iou": None, "max_instances": 3,
                                                      "box_detector": "oidv4", "box_min_score": 0.6})
    save_model_file(tmp_path / "m.pt", build_model_file(backend, bank, config, {}))
    det = Detector.load(tmp_path / "m.pt")
    assert det.options.cross_category_iou is None and det.options.max_instances == 3
    assert det.options.box_detector == "oidv4" and det.options.box_min_score == 0.6
    assert Detector.load(tmp_path / "m.pt", box_detector=None).options.box_detector is None
    assert det.options.categories is None and det.options.threads is None


def test_cell_pixels_and_cell_size_in_the_callers_image(tiny_model):
    from lightproto.geometry import cell_centers

    det = Detector.load(tiny_model)  # 128 x 160 input, stride 4
    H, W = det.backend.input_size
    np.testing.assert_array_equal(det.cell_pixels((H, W), (H // 4, W // 4)), cell_centers(H // 4, W // 4, 4))
    assert det.cell_size((H, W)) == 4.0 and det.cell_size((2 * H, 2 * W)) == 8.0
    big = det.cell_pixels((2 * H, 2 * W), (H // 4, W // 4))
    np.testing.assert_allclose(big, (cell_centers(H // 4, W // 4, 4) + 0.5) * 2 - 0.5, atol=0)
    assert not big.flags.writeable
    _, fm, cell = det.match(np.zeros((2 * H, 2 * W, 3), np.uint8))
    assert cell == det.cell_size((2 * H, 2 * W)) and det.cell_pixels((2 * H, 2 * W), fm.mean.shape[-2:]) is big


def _oracle_feature_maps(det, sample, grid=(120, 160)):
    """Feature maps whose cells hold exactly the features of their ground-truth vertices (foreground 1 there)."""
    import torch

    from lightproto.types import FeatureMaps

    D = det.bank.feature_dim
    mean = torch.zeros(1, D, *grid)
    fg = torch.zeros(1, *grid)
    vf = torch.from_numpy(np.array(det.bank.features, dtype=np.float32))
    for m in oracle_matches(sample, det.bank, 4, grid):
        r, c = torch.from_numpy(m.cells[:, 0]), torch.from_numpy(m.cells[:, 1])
        mean[0, :, r, c] = vf[m.category_id, torch.from_numpy(m.vertex_ids)].T
        fg[0, r, c] = 1.0
    return FeatureMaps(mean, mean.clone(), fg, fg.clone(), 4)


def test_detect_in_boxes_poses_each_box_with_the_given_category(oracle_model, cuboid_dataset):
    """Known answer: on exact vertex features, each ground-truth box gets its object's pose and its score."""
    root, truth = cuboid_dataset
    det = Detector.load(oracle_model)
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    cats, R, t, scales, _ = truth[0]
    fm = _oracle_feature_maps(det, sample)
    boxes = []
    for i in range(len(cats)):
        v, u = np.nonzero(sample.masks[i])
        boxes.append([u.min(), v.min(), u.max(), v.max()])
    scores = np.linspace(0.9, 0.3, len(cats))
    found = det._box_detections(fm, sample.image, sample.camera, 4.0, np.asarray(boxes, float), list(cats), scores)
    assert len(found) == len(cats)
    for i, d in enumerate(found):
        assert d is not None and d.category_id == cats[i] and d.score == pytest.approx(scores[i])
        sym = d.category in ("bottle", "bowl", "can")
        err = (symmetric_rotation_angle_deg if sym else rotation_angle_deg)(d.rotation, R[i])
        assert err < 3.0, (d.category, err)
        np.testing.assert_allclose(d.translation_normalized, t[i] / scales[i], atol=0.03 * np.linalg.norm(t[i] / scales[i]))
    # A box on empty background finds no pose; without scores the detector's own score stays.
    empty = det._box_detections(fm, sample.image, sample.camera, 4.0, np.array([[0.0, 0.0, 15.0, 15.0]]), [0], None)
    assert empty == [None]
    own = det._box_detections(fm, sample.image, sample.camera, 4.0, np.asarray(boxes[:1], float), [cats[0]], None)
    assert own[0] is not None and 0.0 <= own[0].score <= 1.0


def test_box_detections_reuse_a_one_stage_pose_of_the_same_object(oracle_model, cuboid_dataset):
    """A box that a one-stage detection of its category covers takes that pose, re-scored; others are posed."""
    from lightproto.detector.core import detection_boxes_2d

    root, truth = cuboid_dataset
    det = Detector.load(oracle_model)
    sample = next(iter(NOCSDataset(root, camera=CAM)))
    fm = _oracle_feature_maps(det, sample)
    matches, _, cell = det.match_maps(fm, sample.image.shape[:2])
    posed = det.with_options(min_score=0.0).solve(matches, sample.camera, cell, sample.image)
    assert len(posed) >= 2
    boxes = detection_boxes_2d(posed, sample.camera)
    first, second = posed[0], posed[1]
    wrong = next(c for c in range(len(det.categories)) if c != second.category_id)
    cats, scores = [first.category_id, second.category_id, wrong], np.array([0.8, 0.7, 0.6])
    box3 = np.vstack([boxes[0], boxes[1], boxes[1]])
    found = det._box_detections(fm, sample.image, sample.camera, 4.0, box3, cats, scores, posed=posed, reuse_iou=0.5)
    # the first two boxes are the one-stage detections themselves, with the boxes' scores
    for d, p, s in zip(found[:2], posed[:2], scores[:2], strict=True):
        assert d is not None and d.score == s
        np.testing.assert_array_equal(d.rotation, p.rotation)
        np.testing.assert_array_equal(d.translation_normalized, p.translation_normalized)
    # another category on the second box is posed by an extraction of its own, never the bowl's pose
    assert found[2] is None or found[2].category_id == wrong
    # one detection serves one box: the same box twice reuses it once, the other is posed afresh
    twice = det._box_detections(fm, sample.image, sample.camera, 4.0, np.vstack([boxes[0], boxes[0]]),
                                [first.category_id] * 2, None, posed=posed, reuse_iou=0.5)
    assert twice[0] is posed[0] and twice[1] is not posed[0]
    # without reuse (reuse_iou None) every box is extracted: same object, a pose of its own
    fresh = det._box_detections(fm, sample.image, sample.camera, 4.0, box3[:1], cats[:1], None, posed=posed)
    assert fresh[0] is not None and fresh[0] is not posed[0] and fresh[0].category_id == first.category_id


def test_detect_in_boxes_answers_every_box_and_checks_its_arguments(tiny_model):
    det = Detector.load(tiny_model)
    image = np.zeros((96, 128, 3), np.uint8)
    cam = Camera.from_fov(128, 96, 60.0)
    out = det.detect_in_boxes(image, cam, [[10, 10, 60, 50], [0, 0, 127, 95]], ["mug", "bowl"], [0.7, 0.6])
    assert len(out) == 2 and all(d is None or isinstance(d, Detection) for d in out)
    again = det.detect_in_boxes(image, cam, np.array([[10, 10, 60, 50], [0, 0, 127, 95]]), np.array(["mug", "bowl"]))
    assert [d is None for d in again] == [d is None for d in out]  # numpy arrays, as a 2D detector gives them
    for boxes, cats, scores, match in [
        (np.zeros((2, 3)), ["mug", "mug"], None, r"boxes must be \(N, 4\)"),
        ([[5, 5, 5, 9]], ["mug"], None, "u1 > u0"),
        ([[0, 0, 9, np.nan]], ["mug"], None, "finite"),
        ([[0, 0, 9, 9]], ["cup"], None, "unknown"),
        ([[0, 0, 9, 9]], "mug", None, "one per box"),
        ([[0, 0, 9, 9]], ["mug", "bowl"], None, "one per box"),
        ([[0, 0, 9, 9]], ["mug"], [1.5], "scores"),
        ([[0, 0, 9, 9]], ["mug"], [0.5, 0.5], "scores"),
    ]:
        with pytest.raises(InputError, match=match):
            det.detect_in_boxes(image, cam, boxes, cats, scores)


def test_box_seeded_detections_take_precedence_over_what_they_overlap():
    from lightproto.detector.core import _with_seeded

    cam = Camera(500.0, 500.0, 320.0, 240.0, width=640, height=480)

    def at(category, cid, score, x):
        return Detection(category, cid, score, np.eye(3), np.array([x, 0.0, 3.0]), np.array([0.6, 0.6, 0.52]), 0.2)

    seeded = [at("mug", 5, 0.55, 0.0)]
    bowl_on_it, bowl_apart = at("bowl", 1, 0.9, 0.02), at("bowl", 1, 0.3, 1.5)
    out = _with_seeded(seeded, [bowl_on_it, bowl_apart], cam, 0.5)
    assert [d.category for d in out] == ["mug", "bowl"] and out[1] is bowl_apart
    assert [d.score for d in _with_seeded(seeded, [bowl_on_it, bowl_apart], cam, None)] == [0.9, 0.55, 0.3]
    assert _with_seeded([], [bowl_apart], cam, 0.5) == [bowl_apart]


def test_box_detector_option_runs_the_shipped_ssd(tiny_model):
    with pytest.raises(InputError, match="box_detector"):
        Detector.load(tiny_model, box_detector="yolo")
    with pytest.raises(InputError, match="box_min_score"):
        Detector.load(tiny_model, box_min_score=2.0)
    det = Detector.load(tiny_model, box_detector="oidv4", min_score=0.0)
    image = np.asarray(np.random.default_rng(0).integers(0, 255, (96, 128, 3)), np.uint8)
    found = det.boxes_2d(image)
    assert found.boxes.shape == (len(found), 4) and set(found.categories) <= {"bottle", "camera", "laptop", "mug"}
    assert np.all(found.scores >= 0.5)
    timings: dict[str, float] = {}
    det.run(image, Camera.from_fov(128, 96, 60.0), timings=timings)
    assert "boxes2d" in timings
    assert len(Detector.load(tiny_model, box_detector="oidv4", categories=("bowl", "can")).boxes_2d(image)) == 0
    photo = np.asarray(_example_image(), np.uint8)
    cam = EXAMPLE_CAMERA
    one = [det(photo, cam), det(photo, cam)]
    many = list(det.detect_many([photo, photo], cam))
    assert [[d.to_dict() for d in x] for x in many] == [[d.to_dict() for d in x] for x in one]


def _example_image() -> np.ndarray:
    from lightproto.imageio import read_image

    return read_image(EXAMPLE_IMAGE)
