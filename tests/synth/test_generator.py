"""Scenes in memory: ground truth checked against itself, labelling rules, determinism, streams, options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightproto.data.synth import SynthConfig, render_scene, scene_rng, split_key
from lightproto.data.synth.render import render_layout
from lightproto.data.synth.scene import _footprint, _overlap, sample_layout
from lightproto.errors import InputError
from lightproto.geometry import box_corners
from lightproto.types import CATEGORIES, Camera

SMALL = SynthConfig(width=160, height=120)


@pytest.fixture(scope="module")
def scenes():
    return [render_scene(SMALL, "test", i, 0) for i in range(6)]


def _backproject(scene, mask):
    K = scene.camera.K
    v, u = np.nonzero(mask)
    z = scene.depth[mask].astype(np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)


def test_depth_and_pose_give_the_nocs_map(scenes):
    n = 0
    axis = dataclasses.replace(SMALL, mug_frame="axis", category_weights=(0, 0, 0, 0, 0, 1))
    for s in scenes + [render_scene(axis, "test", i, 0) for i in range(2)]:
        for inst in s.targets:
            m = s.instance_map == inst.instance_id
            X_obj = (_backproject(s, m) - inst.translation) @ inst.rotation  # R^T (X - t)
            err = np.abs(X_obj / inst.scale - s.nocs[m]).max() * inst.scale
            assert err < 1e-5, (inst.kind, err)  # metres; the files quantise to 1 mm
            n += 1
    assert n >= 10


def test_gt_box_projects_around_the_instance_mask(scenes):
    for s in scenes:
        K = s.camera.K
        for inst in s.instances:
            pts = box_corners(inst.size * inst.scale) @ inst.rotation.T + inst.translation
            uv = (pts @ K.T)[:, :2] / pts[:, 2:3]
            v, u = np.nonzero(s.instance_map == inst.instance_id)
            assert u.min() >= uv[:, 0].min() - 0.5 and u.max() <= uv[:, 0].max() + 0.5
            assert v.min() >= uv[:, 1].min() - 0.5 and v.max() <= uv[:, 1].max() + 0.5


def test_instance_map_ids_and_labels_agree(scenes):
    for s in scenes:
        ids = {i.instance_id for i in s.instances}
        present = set(np.unique(s.instance_map).tolist()) - {255}
        assert present == ids  # every listed object is visible, every visible id is listed
        for inst in s.instances:
            count = int((s.instance_map == inst.instance_id).sum())
            assert count == inst.visible_pixels
            assert inst.labelled == (inst.category is not None and count >= SMALL.min_visible_pixels)
            assert (inst.category_id >= 0) == (inst.category is not None)
        labelled = np.isin(s.instance_map, [i.instance_id for i in s.targets])
        assert np.all(np.isfinite(s.nocs[labelled])) and np.all(np.isnan(s.nocs[~labelled]))
        assert np.all(s.depth > 0) and np.all(np.isfinite(s.depth))


def test_rotations_are_proper_and_sizes_unit_norm(scenes):
    for s in scenes:
        for inst in s.instances:
            R = inst.rotation
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)
            assert np.linalg.norm(inst.size) == pytest.approx(1.0)
            assert inst.translation[2] > 0


def test_objects_rest_on_the_table_without_overlapping():
    for i in range(8):
        layout = sample_layout(SMALL, scene_rng(0, "train", i))
        feet = []
        for obj in layout.objects:
            if obj.role == "clutter":
                continue
            world = obj.model.mesh.vertices @ obj.rotation.T + obj.position
            assert world[:, 1].min() == pytest.approx(0.0, abs=1e-12)  # standing on the table top y = 0
            yaw = np.arctan2(obj.rotation[0, 2], obj.rotation[0, 0])
            feet.append(_footprint(obj.model, yaw, obj.position[[0, 2]]))
        for a in range(len(feet)):
            for b in range(a):
                assert not _overlap(feet[a], feet[b])


def test_camera_elevation_and_distance_are_in_range():
    for i in range(10):
        layout = sample_layout(SMALL, scene_rng(3, "val", i))
        C = layout.center
        # the optical axis meets the table plane y = 0 at the look-at point
        axis = layout.rotation[2]
        t = -C[1] / axis[1]
        dist = np.linalg.norm(t * axis)
        elev = np.degrees(np.arcsin(-axis[1]))
        assert 0.4 - 1e-9 <= dist <= 1.5 + 1e-9
        assert 15.0 - 1e-9 <= elev <= 75.0 + 1e-9


def test_same_arguments_give_identical_scenes_and_splits_differ():
    a = render_scene(SMALL, "train", 4, 7)
    b = render_scene(SMALL, "train", 4, 7)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.instance_map.tobytes() == b.instance_map.tobytes()
    assert np.array_equal(a.nocs, b.nocs, equal_nan=True) and np.array_equal(a.depth, b.depth)
    for other in (
        render_scene(SMALL, "val", 4, 7),
        render_scene(SMALL, "train", 5, 7),
        render_scene(SMALL, "train", 4, 8),
    ):
        assert other.image.tobytes() != a.image.tobytes()
    names = {i.model_name for i in a.instances}
    assert len(names) == len(a.instances) and all(" " not in n for n in names)


def test_split_streams_are_disjoint():
    assert len({split_key(s) for s in ("train", "val", "test", "real_test", "mine")}) == 5
    draws = {s: scene_rng(0, s, 0).integers(0, 2**62, 4).tolist() for s in ("train", "val", "test")}
    assert len({tuple(v) for v in draws.values()}) == 3
    with pytest.raises(InputError, match="split"):
        split_key("a b")
    with pytest.raises(InputError, match="index"):
        scene_rng(0, "train", -1)


def test_mug_handle_visibility_follows_the_visible_handle_pixels():
    cfg = dataclasses.replace(SMALL, category_weights=(0, 0, 0, 0, 0, 1), objects=(3, 3))
    seen = set()
    for i in range(10):
        s = render_scene(cfg, "train", i, 0)
        rng = scene_rng(0, "train", i)  # the same stream, step by step: layout, then pixels
        layout = sample_layout(cfg, rng)
        px = render_layout(layout, cfg.sensor_effects, cfg.shadows, rng)
        for inst in s.instances:
            k = inst.instance_id - 1
            obj = layout.objects[k]
            mine = px.object_index == k
            assert int(mine.sum()) == inst.visible_pixels
            if obj.model.handle_part is None:
                assert inst.handle_visible
                continue
            handle = int((mine & (px.part == obj.model.handle_part)).sum())
            assert inst.handle_visible == (handle >= max(3, cfg.handle_min_fraction * inst.visible_pixels))
            seen.add(inst.handle_visible)
    assert seen == {True, False}  # both occur: handles hidden behind the body or by other objects


def test_category_weights_and_counts_are_respected():
    cfg = dataclasses.replace(SMALL, category_weights=(0, 0, 0, 1, 0, 0), objects=(2, 2), distractors=(0, 0))
    for i in range(3):
        layout = sample_layout(cfg, scene_rng(0, "train", i))
        roles = [o.role for o in layout.objects]
        assert roles.count("target") <= 2 and roles.count("distractor") == 0
        assert all(o.model.category == "can" for o in layout.objects if o.role == "target")


def test_sensor_effects_flag_and_custom_camera():
    cam = Camera(150.0, 150.0, 80.0, 60.0, 160, 120)
    plain = render_scene(dataclasses.replace(SMALL, sensor_effects=False, camera=cam), "train", 0, 0)
    noisy = render_scene(dataclasses.replace(SMALL, camera=cam), "train", 0, 0)
    assert plain.camera == cam
    np.testing.assert_array_equal(plain.instance_map, noisy.instance_map)  # same scene, other pixels
    assert plain.image.tobytes() != noisy.image.tobytes()


#: (field, bad value) pairs; every one must raise InputError naming the field.
BAD_OPTIONS = [
    ("width", 4),
    ("height", 0.5),
    ("objects", (0, 3)),
    ("objects", (5, 2)),
    ("distractors", (-1, 2)),
    ("category_weights", (1, 1)),
    ("category_weights", (0, 0, 0, 0, 0, 0)),
    ("repeat_prob", 1.5),
    ("elevation_deg", (10, 95)),
    ("distance_m", (0.0, 1.0)),
    ("roll_deg", -1),
    ("shadows", 1),
    ("sensor_effects", "yes"),
    ("min_visible_pixels", 0),
    ("handle_min_fraction", 2.0),
    ("clutter", (0, 99)),
    ("camera", Camera(500.0, 500.0, 320.0, 240.0, 640, 480)),
    ("mug_frame", "handle"),
]


@pytest.mark.parametrize("name,value", BAD_OPTIONS)
def test_config_rejects_bad_values_naming_the_field(name, value):
    with pytest.raises(InputError, match=name.split("[")[0]):
        dataclasses.replace(SMALL, **{name: value})


def test_config_defaults_and_round_trip():
    cfg = SynthConfig()
    assert (cfg.width, cfg.height, cfg.objects, cfg.elevation_deg, cfg.distance_m) == (
        640,
        480,
        (1, 8),
        (15.0, 75.0),
        (0.4, 1.5),
    )
    assert cfg.intrinsics.fx == 591.0125 and cfg.intrinsics.cy == 244.11084  # REAL275 (PAPER_NOTES E.3)
    assert SMALL.intrinsics.fx == pytest.approx(591.0125 / 4)
    assert SynthConfig.from_dict(cfg.to_dict()) == cfg
    cam = dataclasses.replace(SMALL, camera=Camera(100.0, 100.0, 80.0, 60.0, 160, 120))
    assert SynthConfig.from_dict(cam.to_dict()) == cam
    assert len(cfg.category_weights) == len(CATEGORIES)
