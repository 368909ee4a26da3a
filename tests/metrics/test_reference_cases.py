"""Every reference case and every per-pair primitive of both official evaluators, to 1e-6.

The expected values are the official evaluators' own outputs (UniDP's ``run_evaluation`` at 8474dad,
LaPose's ``evaluate.evaluate`` at c0bce1d), stored in tests/metrics/cases (copies of
shared/metric_cases). NaN must come out as NaN and only there.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.metrics import box_iou, evaluate, normalize_rt, rotation_error_deg, shift_error

from .casefiles import assert_close_nan, case_names, case_records, get_case, load

PROTOCOLS = ("unidp", "lapose")
CASES = [(p, n) for p in PROTOCOLS for n in case_names(p)]
FAMILIES = ("absolute", "scale_agnostic")


@pytest.fixture(scope="module")
def reports() -> dict[tuple[str, str], object]:
    return {(p, n): evaluate(case_records(get_case(p, n)), p) for p, n in CASES}


def test_case_files_are_complete():
    # 20 public cases per protocol, the same inputs in both files, 80 primitive pairs each
    assert case_names("unidp") == case_names("lapose")
    assert len(CASES) == 40
    assert len(load("unidp")["primitive_cases"]) == len(load("lapose")["primitive_cases"]) == 80
    assert load("unidp")["format"] == "uni_dp-metric-reference-v1"
    assert load("lapose")["format"] == "lapose-metric-reference-v1"


def _check_ap_arrays(rep, exp_set: dict, name: str) -> None:
    for fam in FAMILIES:
        exp, got = exp_set[fam], rep.family(fam)
        assert list(got.iou_thresholds) == exp["iou_thresholds"]
        assert list(got.degree_thresholds) == exp["degree_thresholds"]
        assert list(got.shift_thresholds) == exp["shift_thresholds"]
        for row, cat in enumerate(got.categories):
            assert_close_nan(got.iou_ap[row], exp["iou_ap"][cat], what=f"{name} {fam} iou_ap {cat}")
            assert_close_nan(got.pose_ap[row], exp["pose_ap"][cat], what=f"{name} {fam} pose_ap {cat}")
        assert_close_nan(got.iou_ap_mean, exp["iou_ap"]["mean"], what=f"{name} {fam} iou_ap mean")
        assert_close_nan(got.pose_ap_mean, exp["pose_ap"]["mean"], what=f"{name} {fam} pose_ap mean")


def _check_named_percentages(rep, exp_set: dict, name: str) -> None:
    d = rep.to_dict()
    assert list(d) == ["scale_agnostic", "absolute"]
    for fam in FAMILIES:
        exp = exp_set[fam]
        # exactly the metric names of the reference, in its order
        assert list(d[fam]["mean"]) == list(exp["mean_percent"])
        assert list(d[fam]["per_class"]) == list(exp["per_class_percent"])
        for metric, value in exp["mean_percent"].items():
            assert_close_nan(d[fam]["mean"][metric], value, what=f"{name} {fam} mean {metric}")
        for cat, values in exp["per_class_percent"].items():
            assert list(d[fam]["per_class"][cat]) == list(values)
            for metric, value in values.items():
                assert_close_nan(d[fam]["per_class"][cat][metric], value, what=f"{name} {fam} {cat} {metric}")


def _check_expected(check, rep, case: dict) -> None:
    """Assert ``case["expected"]``; a knife-edge case may match ``expected_alt`` instead, else it skips.

    Knife-edge cases (exact copies) put ``arccos`` on one ulp of LAPACK's ``det``, so the official
    evaluators' own numbers depend on the CPU and BLAS kernel: the case file stores the set of the CPU
    that made it and the set of an AMD Zen3 with OpenBLAS's Haswell kernel. Each set is asserted exactly
    (to 1e-6); a third CPU may round a third way, and then the case says nothing and is skipped with the
    case file's reason. The quirk itself is pinned CPU-independently by
    ``test_nan_rotation_quirk_on_a_constructed_anisotropic_case``.
    """
    try:
        check(rep, case["expected"], case["name"])
        return
    except AssertionError as first:
        if "expected_alt" not in case:
            raise
        try:
            check(rep, case["expected_alt"], case["name"] + " (expected_alt)")
        except AssertionError as second:
            pytest.skip(f"{case['knife_edge_note']} Neither set matches here: {first}; {second}")


@pytest.mark.parametrize("protocol,name", CASES)
def test_case_ap_arrays(reports, protocol, name):
    _check_expected(_check_ap_arrays, reports[(protocol, name)], get_case(protocol, name))


@pytest.mark.parametrize("protocol,name", CASES)
def test_case_named_percentages(reports, protocol, name):
    _check_expected(_check_named_percentages, reports[(protocol, name)], get_case(protocol, name))


def test_knife_edge_cases_are_the_exact_copy_ones():
    # only the two exact-copy cases carry an alternative set, with its reason, in both protocols
    for protocol in PROTOCOLS:
        alt = [c["name"] for c in load(protocol)["cases"] if "expected_alt" in c]
        assert sorted(alt) == ["edge_nan_fallback", "sanity_exact_copy"]
        for n in alt:
            assert "knife edge" in get_case(protocol, n)["knife_edge_note"]


def _symmetries(pair: dict) -> tuple[bool, str]:
    c, hv = pair["class_name"], pair["handle_visible"]
    y_symmetric = c in ("bottle", "bowl", "can") or (c == "mug" and hv == 0)
    return y_symmetric, "y" if y_symmetric else "none"


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_primitive_cases(protocol):
    pairs = load(protocol)["primitive_cases"]
    P = np.array([p["pred_RT"] for p in pairs])
    G = np.array([p["gt_RT"] for p in pairs])
    ps = np.array([p["pred_size"] for p in pairs])
    gs = np.array([p["gt_size"] for p in pairs])
    sym = np.array([_symmetries(p)[0] for p in pairs])
    mode = [_symmetries(p)[1] for p in pairs]
    got = {
        "iou_3d": box_iou(P, ps, G, gs, sym),
        "niou_3d": box_iou(normalize_rt(P), ps, normalize_rt(G), gs, sym),
        "rot_err_deg": rotation_error_deg(P, G, mode),
        "shift_cm": shift_error(P, G),
        "rot_err_deg_normalized_input": rotation_error_deg(normalize_rt(P), normalize_rt(G), mode),
        "shift_normalized_x100": shift_error(normalize_rt(P), normalize_rt(G)),
    }
    for key, values in got.items():
        expected = [p["expected"][key] for p in pairs]
        assert_close_nan(values, expected, what=f"{protocol} primitive {key}")
    # and one pair at a time gives the same numbers as the batch
    single = box_iou(P[3], ps[3], G[3], gs[3], bool(sym[3]))
    assert isinstance(single, float) and single == pytest.approx(got["iou_3d"][3], abs=1e-15)


def test_order_matters_for_unidp_not_for_lapose(reports):
    # edge_order_A / B: identical data, predictions reversed within each image (quirk Q1 vs L3)
    a, b = reports[("unidp", "edge_order_A")], reports[("unidp", "edge_order_B")]
    assert abs(a.scale_agnostic.mean_percent["NIoU25"] - b.scale_agnostic.mean_percent["NIoU25"]) > 1.0
    a, b = reports[("lapose", "edge_order_A")], reports[("lapose", "edge_order_B")]
    np.testing.assert_array_equal(a.scale_agnostic.iou_ap, b.scale_agnostic.iou_ap)
    np.testing.assert_array_equal(a.absolute.pose_ap, b.absolute.pose_ap)


def test_exact_copies_nan_quirk_decides_the_numbers(reports):
    # Q6 on the stored exact-copy case: IoU is 100 on every CPU; the pose numbers are the official
    # evaluator's on this CPU, i.e. one of the two stored sets (50.1 / 55.3 where the cases were made,
    # 55.7 on an AMD Zen3 with OpenBLAS Haswell), or the test skips (see _check_expected).
    u = reports[("unidp", "sanity_exact_copy")]
    assert u.absolute.mean_percent["IoU75"] == 100.0
    case = get_case("unidp", "sanity_exact_copy")
    sets = [case["expected"], case["expected_alt"]]
    got = round(u.absolute.mean_percent["5deg5cm"], 1)
    known = [round(e["absolute"]["mean_percent"]["5deg5cm"], 1) for e in sets]
    assert known[0] == 50.1 and known[0] != known[1]
    if got not in known:
        pytest.skip(f"{case['knife_edge_note']} Here 5deg5cm = {got}, stored {known}")
    assert got < 100.0  # NaN fails in UniDP ...
    assert reports[("lapose", "sanity_exact_copy")].absolute.mean_percent["5deg5cm"] == 100.0  # ... passes in LaPose


def _one_camera_record(pred_RT: np.ndarray, gt_RT: np.ndarray) -> list[dict[str, np.ndarray]]:
    size = np.array([[0.6, 0.5, 0.6]])
    return [
        {
            "gt_class_ids": np.array([3]),  # camera: no symmetry, so the full trace formula applies
            "gt_RTs": gt_RT[None],
            "gt_scales": size,
            "gt_handle_visibility": np.array([1]),
            "pred_class_ids": np.array([3]),
            "pred_RTs": pred_RT[None],
            "pred_scales": size,
            "pred_scores": np.array([0.9]),
        }
    ]


def test_nan_rotation_quirk_on_a_constructed_anisotropic_case():
    # Q6 / L1 without a knife edge: a prediction RT = [D s R | t] with an anisotropic D. The evaluators
    # normalise by cbrt(det), so the cosine is (tr(D) / cbrt(det D) - 1) / 2 = (3 / cbrt(0.96) - 1) / 2
    # = 1.0207 > 1 by construction, far from rounding on any CPU: arccos gives NaN. UniDP fails NaN at
    # every threshold (even 360 deg), LaPose passes it at every one; the box IoU is unaffected.
    s, t = 0.3, [0.05, 0.02, 1.0]
    gt = np.eye(4)
    gt[:3, :3] *= s
    gt[:3, 3] = t
    pred = gt.copy()
    pred[:3, :3] = np.diag([1.2, 1.0, 0.8]) @ gt[:3, :3]
    assert (3.0 / np.cbrt(0.96) - 1) / 2 > 1.02
    assert np.isnan(rotation_error_deg(pred, gt))
    assert rotation_error_deg(pred, gt, clip=True) == 0.0
    uni = evaluate(_one_camera_record(pred, gt), "unidp").to_dict()
    lap = evaluate(_one_camera_record(pred, gt), "lapose").to_dict()
    for d in (uni, lap):
        assert d["absolute"]["per_class"]["camera"]["IoU50"] == 100.0
        assert d["scale_agnostic"]["per_class"]["camera"]["NIoU50"] == 100.0
    for metric in ("5deg5cm", "10deg10cm", "5cm", "10deg"):
        assert uni["absolute"]["per_class"]["camera"][metric] == 0.0
        assert lap["absolute"]["per_class"]["camera"][metric] == 100.0
    for metric in ("5deg0.2d", "10deg0.5d", "0.5d"):
        assert uni["scale_agnostic"]["per_class"]["camera"][metric] == 0.0
        assert lap["scale_agnostic"]["per_class"]["camera"][metric] == 100.0
    # the control: a rotation 0.5 deg off (no NaN) passes 5deg5cm in both
    a = np.radians(0.5)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    near = gt.copy()
    near[:3, :3] = ry @ gt[:3, :3]
    for protocol in PROTOCOLS:
        d = evaluate(_one_camera_record(near, gt), protocol).to_dict()
        assert d["absolute"]["per_class"]["camera"]["5deg5cm"] == 100.0
