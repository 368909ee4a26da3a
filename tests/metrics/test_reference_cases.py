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


@pytest.mark.parametrize("protocol,name", CASES)
def test_case_ap_arrays(reports, protocol, name):
    rep = reports[(protocol, name)]
    case = get_case(protocol, name)
    for fam in FAMILIES:
        exp, got = case["expected"][fam], rep.family(fam)
        assert list(got.iou_thresholds) == exp["iou_thresholds"]
        assert list(got.degree_thresholds) == exp["degree_thresholds"]
        assert list(got.shift_thresholds) == exp["shift_thresholds"]
        for row, cat in enumerate(got.categories):
            assert_close_nan(got.iou_ap[row], exp["iou_ap"][cat], what=f"{name} {fam} iou_ap {cat}")
            assert_close_nan(got.pose_ap[row], exp["pose_ap"][cat], what=f"{name} {fam} pose_ap {cat}")
        assert_close_nan(got.iou_ap_mean, exp["iou_ap"]["mean"], what=f"{name} {fam} iou_ap mean")
        assert_close_nan(got.pose_ap_mean, exp["pose_ap"]["mean"], what=f"{name} {fam} pose_ap mean")


@pytest.mark.parametrize("protocol,name", CASES)
def test_case_named_percentages(reports, protocol, name):
    rep = reports[(protocol, name)]
    case = get_case(protocol, name)
    d = rep.to_dict()
    assert list(d) == ["scale_agnostic", "absolute"]
    for fam in FAMILIES:
        exp = case["expected"][fam]
        # exactly the metric names of the reference, in its order
        assert list(d[fam]["mean"]) == list(exp["mean_percent"])
        assert list(d[fam]["per_class"]) == list(exp["per_class_percent"])
        for metric, value in exp["mean_percent"].items():
            assert_close_nan(d[fam]["mean"][metric], value, what=f"{name} {fam} mean {metric}")
        for cat, values in exp["per_class_percent"].items():
            assert list(d[fam]["per_class"][cat]) == list(values)
            for metric, value in values.items():
                assert_close_nan(d[fam]["per_class"][cat][metric], value, what=f"{name} {fam} {cat} {metric}")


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
    # Q6: bit-exact copies give NaN rotation errors for some pairs: UniDP fails them (50.1 / 55.3),
    # LaPose passes them (L1: 100).
    u = reports[("unidp", "sanity_exact_copy")]
    assert round(u.absolute.mean_percent["5deg5cm"], 1) == 50.1
    assert round(u.scale_agnostic.mean_percent["5deg0.2d"], 1) == 55.3
    assert u.absolute.mean_percent["IoU75"] == 100.0
    assert reports[("lapose", "sanity_exact_copy")].absolute.mean_percent["5deg5cm"] == 100.0
