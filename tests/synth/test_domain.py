"""Real-photo domain randomisation and object-free samples in SynthNOCS; issue 13 items 8 and 25."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from lightproto.cli import main
from lightproto.data.nocs import NOCSDataset
from lightproto.data.synth import SynthConfig, SynthDataset, generate, render_scene, to_nocs_sample
from lightproto.errors import InputError
from lightproto.testing.photos import write_gradient_photos

MAGENTA = (255, 0, 255)  # RGB; a colour the procedural textures and the shading never make exactly


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    return str(write_gradient_photos(tmp_path_factory.mktemp("photos"), n=3, size=(300, 400), seed=0))


@pytest.fixture(scope="module")
def magenta(tmp_path_factory):
    d = tmp_path_factory.mktemp("magenta")
    cv2.imwrite(str(d / "m.png"), np.full((300, 400, 3), MAGENTA[::-1], np.uint8))
    return str(d)


SMALL = SynthConfig(width=160, height=120)


def _same_scene(a, b, image=True):
    assert np.array_equal(a.instance_map, b.instance_map)
    assert np.array_equal(a.nocs, b.nocs, equal_nan=True) and np.array_equal(a.depth, b.depth)
    assert [i.model_name for i in a.instances] == [i.model_name for i in b.instances]
    if image:
        assert np.array_equal(a.image, b.image)


def test_without_photo_dirs_the_record_and_output_are_those_of_the_plain_generator(photos):
    d = SMALL.to_dict()
    assert not any(k.startswith("photo") or k == "negatives" for k in d)  # old synth_config.json still match
    assert SynthConfig.from_dict(d) == SMALL
    with_photos = dataclasses.replace(SMALL, photo_dirs=(photos,), photo_object_prob=0.5)
    assert SynthConfig.from_dict(json.loads(json.dumps(with_photos.to_dict()))) == with_photos
    # photos configured but never drawn: the photo stream is separate, so the image is unchanged too
    never = dataclasses.replace(
        SMALL, photo_dirs=(photos,), photo_background_prob=0.0, photo_surface_prob=0.0,
        photo_object_prob=0.0, photo_distractor_prob=0.0,
    )  # fmt: skip
    for i in range(3):
        _same_scene(render_scene(SMALL, "train", i, 5), render_scene(never, "train", i, 5))


def test_photos_change_colours_only_and_deterministically(photos):
    cfg = dataclasses.replace(SMALL, photo_dirs=(photos,), photo_surface_prob=1.0, photo_object_prob=1.0)
    for i in range(2):
        plain = render_scene(SMALL, "train", i, 1)
        a = render_scene(cfg, "train", i, 1)
        _same_scene(plain, a, image=False)  # same layout, poses, masks, NOCS and depth
        assert np.abs(a.image.astype(int) - plain.image).mean() > 5.0
        _same_scene(a, render_scene(cfg, "train", i, 1))  # bit-identical again
    assert not np.array_equal(render_scene(cfg, "train", 0, 1).image, render_scene(cfg, "train", 0, 2).image)


def test_a_photo_backdrop_fills_the_background_and_never_the_objects(magenta):
    cfg = dataclasses.replace(
        SMALL, photo_dirs=(magenta,), photo_background_prob=1.0, photo_surface_prob=0.0, photo_object_prob=0.0,
        photo_distractor_prob=0.0, clutter=(0, 0), sensor_effects=False,
    )  # fmt: skip
    for i in range(3):
        s = render_scene(cfg, "val", i, 0)
        obj = s.instance_map != 255
        # object edges are blended with their neighbours (anti-aliasing): look 2 px away from them
        near = cv2.dilate(obj.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        is_magenta = (np.abs(s.image.astype(int) - MAGENTA) <= 1).all(axis=2)
        assert is_magenta[~near].all()
        assert obj.any() and is_magenta[obj].mean() < 0.005


def test_photo_textures_reach_room_surfaces_and_objects(magenta):
    cfg = dataclasses.replace(
        SMALL, photo_dirs=(magenta,), photo_background_prob=0.0, photo_surface_prob=1.0, photo_object_prob=1.0,
        photo_distractor_prob=1.0, sensor_effects=False,
    )  # fmt: skip
    s = render_scene(cfg, "val", 1, 0)
    img = s.image.astype(int)
    # magenta albedo under any light: green well below red and blue (white highlights only lift it)
    hue_magenta = (img[..., 1] + 20 < np.minimum(img[..., 0], img[..., 2])) | (img.max(axis=2) < 8)
    bg = s.instance_map == 255
    assert hue_magenta[bg].mean() > 0.95
    assert hue_magenta[~bg].mean() > 0.6  # objects too, apart from highlights and blended edges
    plain = render_scene(SMALL, "val", 1, 0).image.astype(int)
    assert (plain[..., 1] + 20 < np.minimum(plain[..., 0], plain[..., 2])).mean() < 0.5


def test_negatives_round_trip_through_the_writer_and_nocs_dataset(tmp_path, photos):
    cfg = dataclasses.replace(SMALL, photo_dirs=(photos,), negatives=True)
    s = render_scene(cfg, "neg", 0, 0)
    assert s.instances == () and (s.instance_map == 255).all() and np.isnan(s.nocs).all()
    assert s.image.shape == (120, 160, 3) and s.image.std() > 1.0
    report = generate(tmp_path, "neg", 3, seed=0, config=cfg)
    assert report.written == 3
    ds = NOCSDataset(tmp_path, "neg", with_nocs=True, with_depth=True)
    assert len(ds) == 3
    for i, sample in enumerate(ds):
        assert sample.num_instances == 0 and sample.masks.shape == (0, 120, 160)
        assert not sample.ignore_mask.any() and np.isnan(sample.nocs).all()
        assert np.array_equal(sample.image, render_scene(cfg, "neg", i, 0).image)
        mem = to_nocs_sample(render_scene(cfg, "neg", i, 0))
        assert mem.num_instances == 0 and np.array_equal(mem.image, sample.image)
    assert np.array_equal(SynthDataset(3, "neg", 0, cfg)[2].image, ds[2].image)


def test_negatives_need_photos_and_resuming_with_another_photo_set_is_refused(tmp_path, photos):
    with pytest.raises(InputError, match="photo_dirs"):
        SynthConfig(negatives=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="at least one image"):
        render_scene(SynthConfig(width=64, height=48, photo_dirs=(str(empty),), negatives=True), "neg", 0, 0)
    mine = write_gradient_photos(tmp_path / "mine", n=2, size=(300, 400), seed=0)
    cfg = SynthConfig(width=64, height=48, photo_dirs=(str(mine),), negatives=True)
    generate(tmp_path / "ds", "neg", 1, config=cfg)
    cv2.imwrite(str(mine / "new.png"), np.zeros((300, 300, 3), np.uint8))
    from lightproto.data.synth.photos import _SHARED

    _SHARED.clear()  # a new process would list the folder again
    with pytest.raises(InputError, match="other options"):
        generate(tmp_path / "ds", "neg", 2, config=cfg)


def test_cli_photos_and_negatives(tmp_path, photos, capsys):
    out = tmp_path / "ds"
    common = ["--size", "64x48", "--no-progress"]
    assert main(["synth", str(out), "--split", "neg", "--images", "2", "--negatives", photos, *common]) == 0
    assert main(["synth", str(out), "--split", "train", "--images", "2", "--photos", photos, *common]) == 0
    assert len((out / "neg_list.txt").read_text().split()) == 2
    rec = json.loads((out / "train" / "synth_config.json").read_text())
    assert rec["config"]["photo_dirs"] == [photos] and rec["config"]["photo_background_prob"] == 0.3
    capsys.readouterr()
    assert main(["synth", str(out), "--photos", photos, "--negatives", photos, *common]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["synth", str(tmp_path / "other"), "--photos", str(tmp_path / "nowhere"), *common]) == 2
    assert capsys.readouterr().err.startswith("error: folders must be existing")
    assert not (tmp_path / "other").exists()
    with pytest.raises(SystemExit):
        main(["synth", str(out), "--photos", photos, "--photo-background", "1.5", *common])


# ------------------------------------------------------------------ issue 13, item 25: split names


@pytest.mark.parametrize("split", ["..", ".", "../x", "a/b", ".hidden", "a b", "", "x" * 129])
def test_split_names_must_be_plain_names(tmp_path, capsys, split):
    out = tmp_path / "out"
    assert main(["synth", str(out), "--split", split, "--images", "1", "--size", "32x24", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: split must be a plain folder name") and err.count("\n") == 1
    assert [p.name for p in tmp_path.iterdir()] == []  # nothing written, above OUT or inside it
    with pytest.raises(InputError, match="split"):
        generate(out, split, 1)


def test_plain_split_names_still_work(tmp_path):
    for split in ("real_train", "neg-2", "v1.2"):
        assert generate(tmp_path, split, 1, config=SynthConfig(width=32, height=24, objects=(1, 1))).written == 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["neg-2", "real_train", "v1.2"]


# ------------------------------------------------------------------ issue 13, item 8: killed first run

_KILLED_RUN = """
import os, sys
import cv2
import lightproto.data.synth.dataset as ds
ds._LIST_EVERY_S = 0.0  # rewrite the list after every image (normally every 10 s)
real = ds.write_scene
def write_scene(prefix, scene):
    if scene.index < 2:
        return real(prefix, scene)
    # the third image dies like kill -9 half-way (no finally runs): its colour PNG is written, its label never
    os.makedirs(os.path.dirname(str(prefix)), exist_ok=True)
    cv2.imwrite(str(prefix) + "_color.png", scene.image[..., ::-1].copy())
    os._exit(137)
ds.write_scene = write_scene
from lightproto.cli import main
main(["synth", sys.argv[1], "--split", "train", "--images", "5", "--size", "48x36", "--no-progress"])
"""


def test_a_first_run_killed_mid_image_leaves_nothing_half_written_to_read(tmp_path):
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    r = subprocess.run([sys.executable, "-c", _KILLED_RUN, str(out)], env=env, capture_output=True, timeout=120)
    assert r.returncode == 137, r.stderr.decode()
    assert (out / "train" / "00000" / "0002_color.png").is_file()  # the half-written image is there
    assert not (out / "train" / "00000" / "0002_label.pkl").exists()
    ds = NOCSDataset(out, "train")  # what `lightproto train --data OUT::train` opens
    assert [p[-4:] for p in ds.paths] == ["0000", "0001"]
    for sample in ds:  # every listed image reads (train would abort on the half-written one)
        assert sample.image.shape == (36, 48, 3)
    # the resumed run finishes it and lists all five
    assert main(["synth", str(out), "--split", "train", "--images", "5", "--size", "48x36", "--no-progress"]) == 0
    assert len(NOCSDataset(out, "train")) == 5


@pytest.mark.slow
def test_train_runs_on_a_mix_with_negatives_and_the_foreground_loss_sees_them(tmp_path, photos):
    data = tmp_path / "data"
    common = ["--size", "64x48", "--no-progress"]
    assert main(["synth", str(data), "--split", "train", "--images", "3", "--photos", photos, *common]) == 0
    assert main(["synth", str(data), "--split", "neg", "--images", "2", "--negatives", photos, *common]) == 0
    backend = ["--backend-config", '{"preset": "tiny", "input_size": [48, 64]}', "--batch-size", "2"]
    run = ["--warmup", "1", "--log-every", "1", "--threads", "1", "--n-vertices", "64", *backend]
    mix = [f"{data}::train", f"{data}::neg"]
    assert (
        main(
            [
                "train",
                "--data",
                *mix,
                "--weights",
                "0.8",
                "0.2",
                "--iterations",
                "3",
                "--out",
                str(tmp_path / "a"),
                *run,
            ]
        )
        == 0
    )
    # negatives alone: no vertex is visible (no contrastive term), the dice loss on the empty masks is all there is
    assert main(["train", "--data", mix[1], "--iterations", "2", "--out", str(tmp_path / "b"), *run]) == 0
    rows = [json.loads(line) for line in (tmp_path / "b" / "train.jsonl").read_text().splitlines()]
    rows = [r for r in rows if "dice_mean" in r]
    assert rows and all(r["contrast_mean"] == 0.0 and r["dice_mean"] > 0.5 for r in rows)
