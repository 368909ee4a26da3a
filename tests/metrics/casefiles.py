"""Shared helpers: the reference case files, their records, NaN-aware comparison, random records.

The case files are copies of shared/metric_cases/public_cases.json (UniDP's official evaluator) and
shared/metric_cases/public_cases_lapose.json (LaPose's); their schema is in METRICS.md §0.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from lightproto.testing.poses import random_axis_angle_rotation as rotation
from lightproto.testing.poses import similarity_matrix as rt

CASE_DIR = Path(__file__).parent / "cases"
CASE_FILES = {"unidp": "public_cases.json", "lapose": "public_cases_lapose.json"}
TOL = 1e-6


@functools.cache
def load(protocol: str) -> dict[str, Any]:
    with open(CASE_DIR / CASE_FILES[protocol]) as f:
        return json.load(f)


def case_names(protocol: str) -> list[str]:
    return [c["name"] for c in load(protocol)["cases"]]


def get_case(protocol: str, name: str) -> dict[str, Any]:
    return next(c for c in load(protocol)["cases"] if c["name"] == name)


def case_records(case: dict[str, Any]) -> list[dict[str, np.ndarray]]:
    """The case's images as result records, fed as METRICS.md §0 says (int ids, float64, empty shapes)."""
    out = []
    for im in case["images"]:
        g, p = im["gt"], im["pred"]
        out.append(
            {
                "gt_class_ids": np.array(g["class_ids"], dtype=np.int64),
                "gt_RTs": np.array(g["RTs"], dtype=np.float64).reshape(-1, 4, 4),
                "gt_scales": np.array(g["sizes"], dtype=np.float64).reshape(-1, 3),
                "gt_handle_visibility": np.array(g["handle_visible"], dtype=np.int64),
                "pred_class_ids": np.array(p["class_ids"], dtype=np.int64),
                "pred_RTs": np.array(p["RTs"], dtype=np.float64).reshape(-1, 4, 4),
                "pred_scales": np.array(p["sizes"], dtype=np.float64).reshape(-1, 3),
                "pred_scores": np.array(p["scores"], dtype=np.float64),
            }
        )
    return out


def as_float_array(x: Any) -> np.ndarray:
    """JSON values (null = NaN, nested lists) as a float64 array."""
    if isinstance(x, list):
        return np.array([as_float_array(v) for v in x], dtype=np.float64)
    return np.float64(math.nan if x is None else x)


def assert_close_nan(actual: Any, expected: Any, tol: float = TOL, what: str = "") -> None:
    """|actual - expected| <= tol elementwise, NaN equal to NaN (and only to NaN)."""
    a = np.asarray(actual, dtype=np.float64)
    e = as_float_array(expected) if not isinstance(expected, np.ndarray) else expected.astype(np.float64)
    assert a.shape == e.shape, f"{what}: shape {a.shape} != {e.shape}"
    nan_a, nan_e = np.isnan(a), np.isnan(e)
    assert (nan_a == nan_e).all(), f"{what}: NaN pattern differs: {a} vs {e}"
    diff = np.abs(np.where(nan_a, 0.0, a) - np.where(nan_e, 0.0, e))
    assert diff.max(initial=0.0) <= tol, f"{what}: max |diff| {diff.max()} > {tol}"


def random_records(num_images: int, seed: int, classes: tuple[int, ...] = (1, 3, 6)) -> list[dict[str, np.ndarray]]:
    """Small seeded records with crowded groups: noisy predictions, duplicates, wrong classes, misses.

    Few classes so that groups of every shape (1x1, 1xn, nx1, nxm, predictions without gts) occur; no
    exact copies (so no NaN rotation errors) and distinct scores (no ties).
    """
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(num_images):
        n = int(rng.integers(0, 5))
        gc = rng.choice(classes, size=n).astype(np.int64)
        g_rt, g_size, hv = [], [], []
        pc, p_rt, p_size = [], [], []
        for c in gc:
            R, s = rotation(rng), rng.uniform(0.12, 0.3)
            t = [rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.7, 1.0)]
            size = np.array([0.6, 0.5, 0.6]) * np.exp(rng.normal(0, 0.1, 3))
            g_rt.append(rt(R, s, t))
            g_size.append(size)
            hv.append(int(rng.random() < 0.5))
            for _ in range(int(rng.choice([0, 1, 1, 2]))):
                sp = s * np.exp(rng.normal(0, 0.15))
                tp = np.array(t) * (sp / s if rng.random() < 0.5 else 1.0) + rng.normal(0, 0.02, 3)
                pc.append(int(c) if rng.random() < 0.85 else int(rng.choice(classes)))
                p_rt.append(rt(rotation(rng, 25.0) @ R, sp, tp))
                p_size.append(size * np.exp(rng.normal(0, 0.1, 3)))
        for _ in range(int(rng.integers(0, 2))):
            pc.append(int(rng.choice(classes)))
            p_rt.append(rt(rotation(rng), 0.2, [rng.uniform(-0.2, 0.2), 0.0, rng.uniform(0.7, 1.0)]))
            p_size.append(np.array([0.6, 0.5, 0.6]))
        m = len(pc)
        recs.append(
            {
                "gt_class_ids": gc,
                "gt_RTs": np.array(g_rt).reshape(n, 4, 4),
                "gt_scales": np.array(g_size).reshape(n, 3),
                "gt_handle_visibility": np.array(hv, dtype=np.int64),
                "pred_class_ids": np.array(pc, dtype=np.int64),
                "pred_RTs": np.array(p_rt).reshape(m, 4, 4),
                "pred_scales": np.array(p_size).reshape(m, 3),
                "pred_scores": rng.permutation(m) / max(m, 1) + rng.uniform(0, 1e-3, m),
            }
        )
    return recs
