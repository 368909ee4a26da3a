"""DetectorOptions: nested stage options, the flat keywords, their wiring into the solvers, model files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from lightproto import Camera, InputError
from lightproto.detector import FLAT_OPTIONS, MAX_THREADS, SET_BY_DETECTOR, Detector, DetectorOptions
from lightproto.matching import CategoryMatches, MatchOptions
from lightproto.solvers import (
    ColmapOptions,
    ColmapSolver,
    ExtractOptions,
    RefineOptions,
    UsacOptions,
    UsacSolver,
    extract_instances,
)

#: Every keyword of the flat DetectorOptions before the nesting, a value that differs from its
#: default, and where the nested options keep it. Model files and ``--set`` use these names.
OLD_FLAT = {
    "fg_threshold": (0.4, lambda o: o.match.fg_threshold),
    "similarity_threshold": (0.8, lambda o: o.match.similarity_threshold),
    "instance_similarity_threshold": (0.6, lambda o: o.match.instance_similarity_threshold),
    "pnp_threshold_cells": (3.0, lambda o: o.pnp_threshold_cells),
    "refine_threshold_cells": (1.5, lambda o: o.refine_threshold_cells),
    "min_points": (16, lambda o: o.min_points),
    "max_instances": (3, lambda o: o.max_instances),
    "categories": (("mug",), lambda o: o.categories),
    "solver": ("colmap", lambda o: type(o.pnp).__name__.lower().replace("options", "")),
    "max_iters": (500, lambda o: o.pnp.max_iters),
    "confidence": (0.99, lambda o: o.pnp.confidence),
    "refine": (False, lambda o: o.refine is not None),
    "cross_category_iou": (None, lambda o: o.cross_category_iou),
    "seed": (7, lambda o: o.seed),
    "threads": (1, lambda o: o.threads),
}


def test_every_old_flat_keyword_is_still_accepted():
    assert set(OLD_FLAT) <= set(DetectorOptions.field_names())
    for name, (value, read) in OLD_FLAT.items():
        assert read(DetectorOptions(**{name: value})) == value, name
        assert read(DetectorOptions()) != value, name  # the value really changes something


@pytest.mark.parametrize("flat", sorted(FLAT_OPTIONS))
def test_each_flat_keyword_sets_its_nested_field(flat):
    stage, field = FLAT_OPTIONS[flat]
    value = OLD_FLAT[flat][0]
    o = DetectorOptions(**{flat: value})
    assert getattr(getattr(o, stage), field) == value
    assert getattr(o, flat) == value  # read back under the flat name
    others = {f.name for f in dataclasses.fields(getattr(o, stage))} - {field}
    default = getattr(DetectorOptions(), stage)
    assert all(getattr(getattr(o, stage), f) == getattr(default, f) for f in others)
    # flat keywords apply on top of a nested stage given alongside
    nested = {"match": MatchOptions(chunk_cells=64), "pnp": UsacOptions(lm_rounds=1)}[stage]
    both = DetectorOptions(**{stage: nested, flat: value})
    assert getattr(getattr(both, stage), field) == value and getattr(both, stage) != nested


@pytest.mark.parametrize("key", sorted(SET_BY_DETECTOR))
def test_each_stage_field_set_by_the_detector(key):
    stage, field = key
    source = SET_BY_DETECTOR[key]
    value = {"pnp_threshold_cells": 3.0, "refine_threshold_cells": 1.5, "min_points": 16, "seed": 7}[source.field]
    o = DetectorOptions(**{source.field: value})
    got = getattr(o.stage_options(stage, cell_size=5.0), field)
    assert got == (value * 5.0 if source.in_cells else value)
    default = getattr(type(getattr(o, stage))(), field)
    with pytest.raises(InputError, match=f"{stage}.{field} must be left at its default .* {source.field}"):
        DetectorOptions(**{stage: dataclasses.replace(getattr(o, stage), **{field: default + 1})})


def test_stage_options_of_the_defaults_are_the_ones_the_detector_always_used():
    # the options the flat DetectorOptions rebuilt by hand (detector.py before the nesting)
    o = DetectorOptions()
    assert o.solver_options(4.0) == UsacOptions(threshold=8.0, confidence=0.999, max_iters=1000, seed=0)
    assert o.extract_options() == ExtractOptions(seed=0)
    assert o.refine_options(4.0) == RefineOptions(threshold=8.0, seed=0)
    assert isinstance(o.build_solver(4.0), UsacSolver)
    assert isinstance(DetectorOptions(solver="colmap").build_solver(4.0), ColmapSolver)
    assert DetectorOptions(refine=False).refine_options(4.0) is None


def test_nested_stages_keep_every_field():
    o = DetectorOptions(extract=ExtractOptions(max_proposals=12), refine=RefineOptions(loss="soft_l1"),
                        pnp=ColmapOptions(num_threads=2), match=MatchOptions(chunk_cells=64))
    assert o.extract_options().max_proposals == 12 and o.refine_options(4.0).loss == "soft_l1"
    assert o.solver == "colmap" and o.solver_options(4.0).num_threads == 2 and o.match.chunk_cells == 64


def test_switching_the_solver_keeps_the_shared_fields():
    o = DetectorOptions(pnp=UsacOptions(max_iters=300, lm_rounds=1, sampler="napsac"))
    colmap = dataclasses.replace(o, solver="colmap")
    assert isinstance(colmap.pnp, ColmapOptions) and (colmap.pnp.max_iters, colmap.pnp.lm_rounds) == (300, 1)
    back = dataclasses.replace(colmap, solver="usac")
    assert back.pnp == UsacOptions(max_iters=300, lm_rounds=1)  # sampler is not a ColmapOptions field


@pytest.mark.parametrize("solver", ["usac", "colmap"])
def test_asdict_round_trip(solver):
    o = DetectorOptions(solver=solver, min_points=20, refine=RefineOptions(max_nfev=20), categories=("mug",))
    assert DetectorOptions(**dataclasses.asdict(o)) == o
    assert DetectorOptions(**dataclasses.asdict(DetectorOptions(refine=False))).refine is None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"nope": 1}, "unknown"),
        ({"refine": "maybe"}, "refine must be"),
        ({"solver": "magic"}, "solver must be"),
        ({"match": 3}, "match must be a MatchOptions"),
        ({"pnp": {"sampler": "uniform", "refine": True}}, "pnp fields must be among"),
        ({"extract": {"nope": 1}}, "extract fields must be among"),
        ({"fg_threshold": 1.5}, "fg_threshold"),
        ({"min_points": 5}, "min_points"),
        ({"refine_points": "both"}, "refine_points must be one of .instance., .mean."),
    ],
)
def test_bad_options_raise_input_error(kwargs, match):
    with pytest.raises(InputError, match=match):
        DetectorOptions(**kwargs)


# ----------------------------------------------------------------------------- min_points reaches the solver

def _small_instance(n_u: int = 5, n_v: int = 4, step_px: float = 12.0) -> tuple[np.ndarray, np.ndarray, Camera]:
    """``n_u * n_v`` exact correspondences of one instance: a pixel grid on a curved patch at depth ~2."""
    cam = Camera(577.5, 577.5, 319.5, 239.5, 640, 480)
    u, v = np.meshgrid(300.0 + step_px * np.arange(n_u), 220.0 + step_px * np.arange(n_v))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    x = (uv[:, 0] - cam.cx) / cam.fx
    y = (uv[:, 1] - cam.cy) / cam.fy
    z = 2.0 + 0.6 * (x - x.mean()) ** 2 * 40 + 0.3 * (y - y.mean())  # not planar, not collinear
    camera_points = np.stack([x * z, y * z, z], axis=1)
    centre = camera_points.mean(axis=0)
    return uv, camera_points - centre, cam  # object frame = camera frame shifted to the centre (R = I)


def test_min_points_16_finds_a_20_point_instance_in_the_solver_stage():
    uv, X, cam = _small_instance()
    assert len(uv) == 20
    for o, found in ((DetectorOptions(min_points=16), 1), (DetectorOptions(), 0)):
        hyps = extract_instances(uv, X, cam.K, o.build_solver(4.0), o.min_points, o.max_instances, o.extract_options())
        assert len(hyps) == found
    # before the nesting, min_points=16 still left the solver's own min_inliers=32: nothing found
    legacy = UsacSolver(UsacOptions(threshold=8.0))
    assert extract_instances(uv, X, cam.K, legacy, 16, 10, ExtractOptions()) == []


def test_min_points_16_gives_a_refined_detection_of_a_20_point_instance(model_path):
    uv, X, cam = _small_instance()
    n = len(uv)
    det = Detector.load(model_path)
    m = CategoryMatches(
        category_id=5, points2d=uv, cells=np.zeros((n, 2), np.int64), points3d=X,
        vertex_ids=np.arange(n), scores=np.full(n, 0.9), points3d_instance=X,
        scores_instance=np.full(n, 0.9), instance_valid=np.ones(n, bool),
    )  # fmt: skip
    assert det.solve([m], cam, 4.0) == []  # the default min_points=32
    (d,) = det.with_options(min_points=16).solve([m], cam, 4.0)
    assert d.category == "mug" and d.num_inliers == n and d.refined
    np.testing.assert_allclose(d.rotation, np.eye(3), atol=1e-3)


# ----------------------------------------------------------------------------- model files and keywords


def test_old_flat_model_file_keeps_loading(model_path, tmp_path):
    payload = torch.load(model_path, weights_only=True)
    payload["inference"] = {  # the inference defaults of a model file written before the nesting
        "fg_threshold": 0.5, "similarity_threshold": 0.55, "instance_similarity_threshold": 0.45,
        "pnp_threshold_cells": 2.0, "refine_threshold_cells": 2.5, "min_points": 20, "max_instances": 4,
        "solver": "colmap", "max_iters": 700, "confidence": 0.99, "refine": False, "cross_category_iou": 0.5,
        "seed": 3,
    }  # fmt: skip
    torch.save(payload, tmp_path / "old.pt")
    o = Detector.load(tmp_path / "old.pt").options
    assert (o.match.similarity_threshold, o.match.instance_similarity_threshold) == (0.55, 0.45)
    assert o.solver == "colmap" and (o.pnp.max_iters, o.pnp.confidence) == (700, 0.99)
    assert (o.min_points, o.max_instances, o.seed, o.refine_threshold_cells, o.refine) == (20, 4, 3, 2.5, None)
    assert o.solver_options(4.0).min_inliers == 20
    # the caller's keywords, flat or nested, win over the file's
    o = Detector.load(tmp_path / "old.pt", match=MatchOptions(similarity_threshold=0.9), refine=True).options
    assert o.match.similarity_threshold == 0.9 and o.refine == RefineOptions()
    o = Detector.load(tmp_path / "old.pt", solver="usac", min_points=16).options
    assert isinstance(o.pnp, UsacOptions) and o.pnp.max_iters == 700 and o.min_points == 16


def test_nested_model_file_and_flat_keywords_on_load(model_path):
    # conftest's model file stores dataclasses.asdict(DetectorOptions()): nested stages
    det = Detector.load(model_path, min_points=16, max_iters=200, extract=ExtractOptions(max_proposals=5))
    o = det.options
    assert o.min_points == 16 and o.pnp.max_iters == 200 and o.extract.max_proposals == 5
    clone = det.with_options(similarity_threshold=0.75, refine=False)
    assert clone.options.match.similarity_threshold == 0.75 and clone.options.refine is None
    assert clone.options.pnp.max_iters == 200 and det.options.refine is not None


# ----------------------------------------------------------------------------- threads


def test_detect_leaves_torch_threads_as_it_found_them(model_path):
    before = torch.get_num_threads()
    wanted = 2 if before == 1 else 1
    if wanted > MAX_THREADS:
        pytest.skip("one CPU: no other thread count to set")
    det = Detector.load(model_path, threads=wanted)
    seen: list[int] = []
    hook = det.backend.register_forward_pre_hook(lambda module, args: seen.append(torch.get_num_threads()))
    try:
        det(np.zeros((96, 128, 3), np.uint8), Camera.from_fov(128, 96, 60.0))
        list(det.detect_many([np.zeros((96, 128, 3), np.uint8)] * 2, Camera.from_fov(128, 96, 60.0)))
    finally:
        hook.remove()
    assert seen == [wanted] * 3  # in force while the backend runs, also in the prefetch thread
    assert torch.get_num_threads() == before


def test_options_pickle_and_hash():
    import pickle

    o = DetectorOptions(solver="colmap", min_points=16, refine=False, categories=("mug", "can"))
    again = pickle.loads(pickle.dumps(o))
    assert again == o and hash(again) == hash(o) and again.similarity_threshold == o.match.similarity_threshold
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = o.nope


def test_detect_takes_option_keywords(model_path, monkeypatch):
    import lightproto.detector.core as core

    det = Detector.load(model_path)
    used: list = []
    monkeypatch.setattr(core, "default_detector", lambda: det)
    monkeypatch.setattr(Detector, "run", lambda self, image, camera=None, timings=None: used.append(self) or [])
    cam = Camera.from_fov(128, 96, 60.0)
    assert core.detect(np.zeros((96, 128, 3), np.uint8), cam, min_points=16) == []
    assert used[-1].options.solver_options(4.0).min_inliers == 16 and used[-1].backend is det.backend
    core.detect(np.zeros((96, 128, 3), np.uint8), cam)
    assert used[-1] is det
