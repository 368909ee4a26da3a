"""SynthNOCS on disk: NOCS-layout round trips through the reader, byte-identical files, resume, CLI."""

from __future__ import annotations

import dataclasses
import hashlib
import pickle

import cv2
import numpy as np
import pytest

from lightproto.cli import main
from lightproto.data.nocs import NOCSDataset, is_complete, read_sample
from lightproto.data.synth import (
    SynthConfig,
    SynthDataset,
    contact_sheet,
    generate,
    preview,
    render_scene,
    scene_prefix,
    to_nocs_sample,
    write_scene,
)
from lightproto.errors import InputError

SMALL = SynthConfig(width=160, height=120)


def _digest(folder):
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    report = generate(root, "train", 4, seed=2, config=SMALL)
    return root, report


def test_generate_writes_the_nocs_layout(written):
    root, report = written
    assert (report.written, report.skipped) == (4, 0)
    for i in range(4):
        prefix = scene_prefix(root, "train", i)
        for suffix in ("_color.png", "_mask.png", "_coord.png", "_depth.png", "_meta.txt", "_label.pkl"):
            assert (prefix.parent / (prefix.name + suffix)).is_file()
    assert (root / "train_list.txt").read_text().split() == [f"train/00000/000{i}" for i in range(4)]
    assert scene_prefix(root, "train", 13).as_posix().endswith("train/00001/0003")  # ten images per folder


def test_files_read_back_with_the_ground_truth_within_quantisation(written):
    root, _ = written
    ds = NOCSDataset(root, "train", with_nocs=True, with_depth=True)  # intrinsics from train/camera.json
    assert len(ds) == 4 and ds.camera == SMALL.intrinsics
    checked = 0
    for i, sample in enumerate(ds):
        scene = render_scene(SMALL, "train", i, 2)
        np.testing.assert_array_equal(sample.image, scene.image)  # RGB order kept through the BGR file
        assert [int(x) for x in sample.instance_ids] == [t.instance_id for t in scene.targets]
        assert list(sample.categories) == [t.category for t in scene.targets]
        K = sample.camera.K
        for n in range(sample.num_instances):
            m = sample.masks[n]
            v, u = np.nonzero(m)
            z = sample.depth[m]
            X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
            X_obj = (X - sample.translations[n]) @ sample.rotations[n]
            err = np.linalg.norm(X_obj - sample.scales[n] * sample.nocs[m], axis=1)
            # 1 mm depth steps and 1/255 NOCS steps (at most 0.5/255 * scale per axis)
            bound = 0.0005 * 1.8 + np.sqrt(3) * 0.5 / 255 * sample.scales[n] + 1e-4
            assert err.max() < bound and np.percentile(err, 95) < 0.002, (err.max(), bound)  # 2 mm
            checked += 1
    assert checked >= 4


def test_meta_mask_and_label_agree(written):
    root, _ = written
    for i in range(4):
        prefix = scene_prefix(root, "train", i)
        meta = [line.split() for line in (prefix.parent / (prefix.name + "_meta.txt")).read_text().splitlines()]
        with open(prefix.parent / (prefix.name + "_label.pkl"), "rb") as f:
            label = pickle.load(f)
        mask = cv2.imread(str(prefix.parent / (prefix.name + "_mask.png")), cv2.IMREAD_UNCHANGED)
        ids = set(np.unique(mask).tolist()) - {255}
        assert ids == {int(row[0]) for row in meta}  # meta lists exactly the objects of the mask
        labelled = {int(row[0]): int(row[1]) for row in meta if row[1] != "0"}
        assert dict(zip(label["instance_ids"], label["class_ids"], strict=True)) == labelled
        assert label["model_list"] == [row[2] for row in meta if row[1] != "0"]
        for n, iid in enumerate(label["instance_ids"]):
            v, u = np.nonzero(mask == iid)
            assert label["bboxes"][n].tolist() == [v.min(), u.min(), v.max() + 1, u.max() + 1]
        np.testing.assert_allclose(np.linalg.norm(label["size"], axis=1), 1.0, atol=1e-6)


def test_same_seed_gives_byte_identical_files(written, tmp_path):
    root, _ = written
    generate(tmp_path, "train", 4, seed=2, config=SMALL, workers=2)  # other process count, same files
    a, b = _digest(root / "train"), _digest(tmp_path / "train")
    assert a == b and len(a) == 4 * 6 + 2  # six files per image, synth_config.json, camera.json
    assert (root / "train_list.txt").read_bytes() == (tmp_path / "train_list.txt").read_bytes()


def test_generate_resumes_and_never_trusts_a_half_written_image(tmp_path):
    generate(tmp_path, "val", 3, seed=0, config=SMALL)
    victim = scene_prefix(tmp_path, "val", 1)
    (victim.parent / (victim.name + "_label.pkl")).unlink()  # as if interrupted before the label
    (victim.parent / (victim.name + "_color.png")).write_bytes(b"garbage")
    assert not is_complete(victim)
    report = generate(tmp_path, "val", 4, seed=0, config=SMALL)
    assert (report.written, report.skipped) == (2, 2)
    np.testing.assert_array_equal(
        read_sample(victim, camera=SMALL.intrinsics).image, render_scene(SMALL, "val", 1, 0).image
    )
    with pytest.raises(InputError, match="other options"):
        generate(tmp_path, "val", 4, seed=1, config=SMALL)
    with pytest.raises(InputError, match="other options"):
        generate(tmp_path, "val", 4, seed=0, config=dataclasses.replace(SMALL, sensor_effects=False))


def test_synth_dataset_items_equal_the_written_files(written):
    root, _ = written
    ds = SynthDataset(4, "train", seed=2, config=SMALL)
    disk = read_sample(scene_prefix(root, "train", 3), camera=SMALL.intrinsics)
    mem = ds[3]
    np.testing.assert_array_equal(mem.image, disk.image)
    np.testing.assert_array_equal(mem.masks, disk.masks)
    np.testing.assert_array_equal(mem.bboxes, disk.bboxes)
    np.testing.assert_allclose(mem.rotations, disk.rotations, atol=1e-6)
    np.testing.assert_array_equal(mem.ignore_mask, disk.ignore_mask)
    assert len(ds) == 4 and ds[-1].path == mem.path
    with pytest.raises(IndexError):
        ds[4]


def test_write_scene_and_to_nocs_sample_reject_other_types(tmp_path):
    with pytest.raises(InputError, match="scene"):
        write_scene(tmp_path / "x", object())
    with pytest.raises(InputError, match="scene"):
        to_nocs_sample(None)
    with pytest.raises(InputError, match="count"):
        generate(tmp_path, "train", -1)


def test_contact_sheet_layout():
    scenes = [render_scene(SMALL, "train", i, 0) for i in range(3)]
    sheet = contact_sheet(scenes, thumb_width=80, columns=2)
    assert sheet.shape == (2 * 60, 2 * 3 * 80, 3) and sheet.dtype == np.uint8


def test_cli_writes_resumes_and_previews(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["synth", str(out), "--split", "test", "--images", "2", "--size", "96x72", "--no-progress"]) == 0
    assert "wrote 2 images" in capsys.readouterr().out
    assert main(["synth", str(out), "--split", "test", "--images", "3", "--size", "96x72", "--no-progress"]) == 0
    assert "wrote 1 images, skipped 2" in capsys.readouterr().out
    png = tmp_path / "sheet.png"
    assert main(["synth", "--preview", str(png), "--images", "2", "--size", "96x72", "--categories", "mug,can"]) == 0
    img = cv2.imread(str(png))
    assert img.shape == (2 * 240, 3 * 320, 3)  # two rows of 320 px panels at the 4:3 aspect
    assert preview(
        tmp_path / "p.png", dataclasses.replace(SMALL, width=64, height=48), count=1, thumb_width=64
    ).is_file()


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["synth", str(tmp_path), "--categories", "teapot", "--images", "1"]) == 2
    assert capsys.readouterr().err.startswith("error: categories must be")
    assert main(["synth", "--images", "1"]) == 2
    assert "out must be given" in capsys.readouterr().err
    assert main(["synth", str(tmp_path), "--size", "8x9000", "--images", "1"]) == 2
    assert "height" in capsys.readouterr().err
