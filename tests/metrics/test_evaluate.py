from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.metrics import (
    EvaluationReport,
    Thresholds,
    box_iou,
    default_thresholds,
    dense_thresholds,
    evaluate,
    format_report,
    metric_names,
    shift_error,
)
from lightproto.metrics.report import TABLE_COLUMNS

from . import reference_impl
from .casefiles import case_records, get_case, random_records, rotation, rt

PROTOCOLS = ("unidp", "lapose")
FAMILIES = ("absolute", "scale_agnostic")


def _assert_reports_equal(a: EvaluationReport, b: EvaluationReport, atol: float = 0.0) -> None:
    for fam in FAMILIES:
        np.testing.assert_allclose(a.family(fam).iou_ap, b.family(fam).iou_ap, atol=atol, rtol=0)
        np.testing.assert_allclose(a.family(fam).pose_ap, b.family(fam).pose_ap, atol=atol, rtol=0)


# ------------------------------------------------------------------------------------------ brute force
@pytest.mark.parametrize("protocol", PROTOCOLS)
@pytest.mark.parametrize("seed", [0, 1])
def test_evaluate_matches_scalar_reference_on_crowded_random_records(protocol, seed):
    records = random_records(40, seed)
    shapes = set()
    for r in records:  # the set has groups of every shape: 1x1, 1xn, nx1, nxm, predictions only
        for c in (1, 3, 6):
            shapes.add((min(int((r["pred_class_ids"] == c).sum()), 2), min(int((r["gt_class_ids"] == c).sum()), 2)))
    assert {(1, 1), (1, 2), (2, 1), (2, 2), (1, 0)} <= shapes
    report = evaluate(records, protocol)
    ref = getattr(reference_impl, protocol)
    for fam in FAMILIES:
        got = report.family(fam)
        iou_ap, pose_ap = ref(records, fam, got.iou_thresholds, got.degree_thresholds, got.shift_thresholds)
        np.testing.assert_allclose(got.iou_ap, iou_ap, atol=1e-6, rtol=0)
        np.testing.assert_allclose(got.pose_ap, pose_ap, atol=1e-6, rtol=0)
        assert 0.05 < np.nanmean(got.iou_ap) < 0.95  # the set is neither trivial nor hopeless


# ------------------------------------------------------------------------------------------ properties
def test_unidp_ignores_scores_and_lapose_uses_them():
    records = random_records(30, 2)
    rescored = copy.deepcopy(records)
    rng = np.random.default_rng(0)
    for r in rescored:
        r["pred_scores"] = rng.random(len(r["pred_scores"]))
    _assert_reports_equal(evaluate(records, "unidp"), evaluate(rescored, "unidp"))
    a, b = evaluate(records, "lapose"), evaluate(rescored, "lapose")
    assert not np.allclose(a.absolute.iou_ap, b.absolute.iou_ap)


def test_lapose_does_not_depend_on_prediction_order_without_ties():
    records = random_records(30, 3)
    shuffled = copy.deepcopy(records)
    rng = np.random.default_rng(1)
    for r in shuffled:
        perm = rng.permutation(len(r["pred_class_ids"]))
        for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores"):
            r[k] = r[k][perm]
    _assert_reports_equal(evaluate(records, "lapose"), evaluate(shuffled, "lapose"))
    assert not np.allclose(evaluate(records, "unidp").absolute.iou_ap, evaluate(shuffled, "unidp").absolute.iou_ap)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_consistent_scale_and_depth_error_leaves_scale_agnostic_metrics_unchanged(protocol):
    # Multiplying a prediction's scale and translation by one factor (the monocular ambiguity) changes
    # nothing in the scale-agnostic family, but does change the absolute one.
    records = random_records(30, 4)
    scaled = copy.deepcopy(records)
    rng = np.random.default_rng(2)
    for r in scaled:
        f = rng.uniform(0.7, 1.4, len(r["pred_RTs"]))
        r["pred_RTs"][:, :3, :] *= f[:, None, None]
    a, b = evaluate(records, protocol), evaluate(scaled, protocol)
    for arr in ("iou_ap", "pose_ap"):
        np.testing.assert_allclose(getattr(a.scale_agnostic, arr), getattr(b.scale_agnostic, arr), atol=1e-9)
    assert not np.allclose(a.absolute.iou_ap, b.absolute.iou_ap, atol=1e-3)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_symmetric_categories_ignore_spins_about_y_on_the_grid(protocol):
    # bottle/bowl/can and handle-less mugs: spinning a prediction about its own y axis by a multiple of
    # 18 degrees changes no metric (the IoU sweeps that grid, the rotation error compares y axes).
    records = random_records(30, 5, classes=(1, 2, 4, 6))
    spun = copy.deepcopy(records)
    rng = np.random.default_rng(3)
    for r in spun:
        for i, c in enumerate(r["pred_class_ids"]):
            if c in (1, 2, 4):
                a = math.radians(18.0 * rng.integers(1, 20))
                Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
                r["pred_RTs"][i, :3, :3] = r["pred_RTs"][i, :3, :3] @ Ry
    a, b = evaluate(records, protocol), evaluate(spun, protocol)
    rows = [0, 1, 3]  # bottle, bowl, can
    for fam in FAMILIES:
        np.testing.assert_allclose(a.family(fam).iou_ap[rows], b.family(fam).iou_ap[rows], atol=1e-9)
        np.testing.assert_allclose(a.family(fam).pose_ap[rows], b.family(fam).pose_ap[rows], atol=1e-9)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_evaluate_is_deterministic_and_leaves_records_untouched(protocol):
    records = random_records(20, 6)
    before = copy.deepcopy(records)
    a, b = evaluate(records, protocol), evaluate(records, protocol)
    _assert_reports_equal(a, b)
    for r0, r1 in zip(before, records, strict=True):
        for k in r0:
            np.testing.assert_array_equal(r0[k], r1[k])


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_dense_thresholds_give_the_same_named_metrics(protocol):
    records = random_records(20, 7)
    a = evaluate(records, protocol)
    b = evaluate(
        records, protocol, absolute=dense_thresholds("absolute"), scale_agnostic=dense_thresholds("scale_agnostic")
    )
    assert b.absolute.iou_ap.shape == (6, 101)
    for fam in FAMILIES:
        assert a.family(fam).metric_names == b.family(fam).metric_names
        for name in a.family(fam).metric_names:
            np.testing.assert_allclose(b.family(fam).ap(name), a.family(fam).ap(name), atol=1e-12, equal_nan=True)


def test_custom_thresholds_drop_unavailable_names():
    records = random_records(10, 8)
    rep = evaluate(records, absolute=Thresholds(iou=(0.5,), degrees=(5,), shifts=(2,)))
    assert rep.absolute.metric_names == ("IoU50", "5deg")
    assert rep.absolute.iou_ap.shape == (6, 1) and rep.absolute.pose_ap.shape == (6, 2, 2)
    assert rep.absolute.degree_thresholds == (5.0, 360.0) and rep.absolute.shift_thresholds == (2.0, 1e5)
    assert list(rep.to_dict()["absolute"]["mean"]) == ["IoU50", "5deg"]


# ------------------------------------------------------------------------------------------ edge cases
def _one(gt_ids, pred_ids, gts=None, preds=None, scores=None, hv=None):
    pose = rt(np.eye(3), 0.2, [0.0, 0.0, 1.0])
    gts = [pose] * len(gt_ids) if gts is None else gts
    preds = [pose] * len(pred_ids) if preds is None else preds
    rec = {
        "gt_class_ids": np.array(gt_ids, dtype=np.int64),
        "gt_RTs": np.array(gts).reshape(-1, 4, 4),
        "gt_scales": np.full((len(gt_ids), 3), 0.577),
        "pred_class_ids": np.array(pred_ids, dtype=np.int64),
        "pred_RTs": np.array(preds).reshape(-1, 4, 4),
        "pred_scales": np.full((len(pred_ids), 3), 0.577),
        "pred_scores": np.linspace(0.9, 0.5, len(pred_ids)) if scores is None else np.array(scores),
    }
    if hv is not None:
        rec["gt_handle_visibility"] = np.array(hv)
    return rec


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_empty_inputs_give_zero_not_errors(protocol):
    for records in ([], [_one([], [])], [_one([], [])] * 3):
        rep = evaluate(records, protocol)
        assert rep.num_images == len(records)
        for fam in FAMILIES:
            assert all(v == 0.0 for v in rep.family(fam).mean_percent.values())


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_predictions_without_gt_make_iou_nan_and_pose_zero(protocol):
    # Q12 / L12: class with predictions but no gt -> NaN IoU APs (and NaN IoU mean), pose APs 0
    rep = evaluate([_one([3], [3, 6])], protocol)
    per = rep.absolute.per_class_percent
    assert math.isnan(per["mug"]["IoU50"]) and per["mug"]["5deg5cm"] == 0.0
    assert math.isnan(rep.absolute.mean_percent["IoU50"])
    assert not math.isnan(rep.absolute.mean_percent["5deg5cm"])
    text = json.dumps(rep.to_dict())
    assert "NaN" in text and math.isnan(json.loads(text)["absolute"]["mean"]["IoU50"])


def test_missing_handle_visibility_means_visible():
    # a mug with a visible handle is not y-symmetric: a 90 degree spin about y is a 90 degree error
    spin = rt(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), 0.2, [0.0, 0.0, 1.0])
    gt = rt(np.eye(3), 0.2, [0.0, 0.0, 1.0])
    visible = evaluate([_one([6], [6], gts=[gt], preds=[spin])])
    hidden = evaluate([_one([6], [6], gts=[gt], preds=[spin], hv=[0])])
    explicit = evaluate([_one([6], [6], gts=[gt], preds=[spin], hv=[1])])
    assert visible.absolute.per_class_percent["mug"]["10deg"] == 0.0
    assert hidden.absolute.per_class_percent["mug"]["10deg"] == 100.0
    _assert_reports_equal(visible, explicit)


def test_unidp_sym_classes_decide_the_iou_sweep_only():
    # Q8: sym_classes changes the IoU of a spun camera (x != z extents) but not its rotation error
    R = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    pred = rt(R, 0.2, [0.0, 0.0, 1.0])
    rec = _one([3], [3], preds=[pred])
    rec["gt_scales"] = rec["pred_scales"] = np.array([[0.8, 0.4, 0.45]])
    plain, swept = evaluate([rec]), evaluate([rec], sym_classes=("camera",))
    assert plain.absolute.per_class_percent["camera"]["IoU75"] == 0.0
    assert swept.absolute.per_class_percent["camera"]["IoU75"] == 100.0
    assert swept.absolute.per_class_percent["camera"]["10deg"] == 0.0  # still a 90 degree error


def test_unidp_pose_gate_uses_niou_in_the_absolute_family():
    # Q4 vs L4: a prediction with the right metric pose but a 30 % scale error: its NIoU is 0 (t/s moves
    # by 23 % of the depth), its metric IoU is not. UniDP drops it from the absolute pose APs; LaPose
    # keeps it (gated by the metric IoU).
    gt = rt(np.eye(3), 0.2, [0.0, 0.0, 1.0])
    pred = rt(np.eye(3), 0.26, [0.0, 0.0, 1.0])
    rec = _one([3], [3], gts=[gt], preds=[pred])
    u, lp = evaluate([rec], "unidp"), evaluate([rec], "lapose")
    assert u.absolute.per_class_percent["camera"]["IoU25"] == 100.0
    assert u.absolute.per_class_percent["camera"]["5deg5cm"] == 0.0
    assert lp.absolute.per_class_percent["camera"]["5deg5cm"] == 100.0


def test_threshold_tests_strict_for_unidp_inclusive_for_lapose():
    # Q3 vs L2: a translation error of exactly 5 cm (float32-exact) fails UniDP's "< 5" and passes
    # LaPose's "<= 5"; a 3 degree rotation keeps the rotation error finite.
    a = math.radians(3.0)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    gt = rt(np.eye(3), 0.25, [0.0, 0.0, 1.0])
    pred = rt(Rx, 0.25, [0.05, 0.0, 1.0])
    assert shift_error(pred, gt) == 5.0
    rec = _one([3], [3], gts=[gt], preds=[pred])
    u, lp = evaluate([rec], "unidp").absolute.per_class_percent, evaluate([rec], "lapose").absolute.per_class_percent
    assert (u["camera"]["5deg5cm"], u["camera"]["5deg10cm"]) == (0.0, 100.0)
    assert lp["camera"]["5deg5cm"] == 100.0
    # IoU0 means IoU > 0: a box touching the gt face to face (IoU exactly 0) is a false positive
    touching = rt(np.eye(3), 0.25, [0.25 * 0.577, 0.0, 1.0])
    rec = _one([3], [3], gts=[gt], preds=[touching])
    assert box_iou(touching, [0.577] * 3, gt, [0.577] * 3) == 0.0
    assert evaluate([rec]).absolute.per_class_percent["camera"]["IoU0"] == 0.0
    nudged = rt(np.eye(3), 0.25, [0.25 * 0.577 - 1e-3, 0.0, 1.0])
    assert evaluate([_one([3], [3], gts=[gt], preds=[nudged])]).absolute.per_class_percent["camera"]["IoU0"] == 100.0


def test_names_follow_the_reference_sets():
    assert metric_names("unidp", "absolute")[:5] == ("IoU0", "IoU10", "IoU25", "IoU50", "IoU75")
    assert "IoU0" not in metric_names("lapose", "absolute") and "60deg" not in metric_names("lapose", "absolute")
    assert default_thresholds("unidp", "absolute").iou == (0.0, 0.1, 0.25, 0.5, 0.75)
    assert default_thresholds("lapose", "absolute").degrees == (5.0, 10.0, 360.0)
    for fam in FAMILIES:  # the paper's table columns exist in both protocols
        for protocol in PROTOCOLS:
            assert set(TABLE_COLUMNS[fam]) <= set(metric_names(protocol, fam))


# ------------------------------------------------------------------------------------------ tables
def test_format_report_tables():
    rep = evaluate(case_records(get_case("unidp", "edge_fp_only_class")), "unidp")
    text = format_report(rep, "table")
    lines = text.splitlines()
    header = next(line for line in lines if "NIoU25" in line).split()
    assert header == list(TABLE_COLUMNS["scale_agnostic"])
    abs_header = next(line for line in lines if "IoU50" in line and "NIoU" not in line).split()
    assert abs_header == list(TABLE_COLUMNS["absolute"])
    mean_sa = next(line for line in lines if line.startswith("mean")).split()
    assert mean_sa[1] == "nan"  # FP-only mug: NaN IoU mean stays visible
    assert mean_sa[4] == f"{rep.scale_agnostic.mean_percent['5deg0.2d']:.1f}"
    assert sum(line.startswith("bottle") for line in lines) == 2  # per-class rows of both families
    md = format_report(rep, "markdown")
    assert "| category | NIoU25 | NIoU50 |" in md and "|---|---:|" in md
    with pytest.raises(InputError, match="fmt"):
        format_report(rep, "html")


# ------------------------------------------------------------------------------------------ errors
def _good():
    return _one([1, 3], [1])


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda r: r.pop("gt_RTs"), r"missing \['gt_RTs'\]"),
        (lambda r: r.update(gt_RTs=np.zeros((2, 3, 4))), "gt_RTs.*shape"),
        (lambda r: r.update(gt_scales=np.ones((1, 3))), "gt_scales.*2 rows"),
        (lambda r: r.update(pred_class_ids=np.array([1.5])), "pred_class_ids.*integer"),
        (lambda r: r.update(gt_class_ids=np.array([0, 3])), r"gt_class_ids.*\[1, 6\]"),
        (lambda r: r.update(pred_class_ids=np.array([7])), "pred_class_ids"),
        (lambda r: r["pred_RTs"].__setitem__((0, 3, 0), 1e-9), r"pred_RTs.*last row"),
        (lambda r: r["gt_RTs"].__setitem__((1, 0, 0), np.nan), "gt_RTs.*finite"),
        (lambda r: r["gt_RTs"].__setitem__((0, 0), -r["gt_RTs"][0, 0]), "gt_RTs.*det"),
        (lambda r: r["pred_scales"].__setitem__((0, 1), 0.0), "pred_scales.*> 0"),
        (lambda r: r.update(gt_handle_visibility=np.array([1, 2])), "gt_handle_visibility.*0 or 1"),
        (lambda r: r.update(gt_handle_visibility=np.array([1])), "gt_handle_visibility.*2 entries"),
        (lambda r: r.update(pred_scores=np.array([np.inf])), "pred_scores.*finite"),
    ],
)
def test_bad_records_raise_naming_record_and_key(mutate, match):
    records = [_one([], []), _good()]
    mutate(records[1])
    with pytest.raises(InputError, match=r"records\[1\]"):
        evaluate(records)
    with pytest.raises(InputError, match=match):
        evaluate(records)


def test_bad_arguments_raise():
    with pytest.raises(InputError, match="protocol"):
        evaluate([_good()], "nocs")
    with pytest.raises(InputError, match="records must be a sequence"):
        evaluate(_good())
    with pytest.raises(InputError, match=r"records\[0\] must be a dict"):
        evaluate([np.zeros(3)])
    rec = _good()
    rec.pop("pred_scores")
    evaluate([rec], "unidp")  # UniDP never reads scores
    with pytest.raises(InputError, match="pred_scores"):
        evaluate([rec], "lapose")
    with pytest.raises(InputError, match="sym_classes"):
        evaluate([_good()], "lapose", sym_classes=("bottle",))
    with pytest.raises(InputError, match="sym_classes"):
        evaluate([_good()], "unidp", sym_classes="bottle")
    with pytest.raises(InputError, match="categories"):
        evaluate([_good()], categories=("a", "a"))
    with pytest.raises(InputError, match="absolute"):
        evaluate([_good()], absolute={"iou": [0.5]})
    with pytest.raises(InputError, match="iou"):
        Thresholds(iou=(1.5,), degrees=(), shifts=())
    with pytest.raises(InputError, match="name"):
        evaluate([_good()]).absolute.ap("IoU33")
    with pytest.raises(InputError, match="category"):
        evaluate([_good()]).absolute.ap("IoU50", "cup")
    with pytest.raises(InputError, match="family"):
        dense_thresholds("relative")


def test_other_category_lists():
    # H6D-like names: ids index the given list; "glass" is IoU-symmetric only if listed (Q8)
    rng = np.random.default_rng(9)
    R = rotation(rng)
    rec = _one([2], [2], gts=[rt(R, 0.2, [0, 0, 1])], preds=[rt(R, 0.2, [0.001, 0, 1])])
    rep = evaluate([rec], categories=("bottle", "glass", "cup"), sym_classes=("glass",))
    assert rep.categories == ("bottle", "glass", "cup")
    assert rep.absolute.per_class_percent["glass"]["IoU75"] == 100.0
    assert math.isclose(rep.absolute.mean_percent["IoU75"], 100 / 3)
    with pytest.raises(InputError, match=r"\[1, 3\]"):
        evaluate([_one([4], [])], categories=("bottle", "glass", "cup"))
