"""The command line: detect and evaluate --data end to end on small inputs, and error handling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lightproto.cli import main
from lightproto.data.nocs import REAL275_CAMERA as CAM
from lightproto.imageio import read_image, write_image
from lightproto.prototypes import PrototypeBank
from lightproto.testing.datasets import write_cuboid_dataset, write_cuboid_sample
from lightproto.types import Camera


def test_detect_writes_json_and_overlays_and_reports_bad_files(model_path, tmp_path, capsys):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    write_image(imgs / "a.png", np.full((120, 160, 3), 90, np.uint8))
    write_image(imgs / "b.jpg", np.full((120, 160, 3), 200, np.uint8))
    (imgs / "c.png").write_bytes(b"corrupt")
    out = tmp_path / "out"
    code = main(["detect", str(imgs), "--model", str(model_path), "--fov", "60", "--out", str(out),
                 "--json", str(tmp_path / "all.json"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "c.png" in err and "1 of 3 images failed" in err
    records = json.loads((tmp_path / "all.json").read_text())
    assert [r["image"].split("/")[-1] for r in records] == ["a.png", "b.jpg"]
    assert all(r["detections"] == [] and r["camera"]["width"] == 160 for r in records)
    assert sorted(p.name for p in out.iterdir()) == ["a.json", "a_overlay.png", "b.json", "b_overlay.jpg"]


def test_detect_overlay_size_quiet_and_reduced_decode(model_path, tmp_path, capsys):
    # a 2400 x 1800 JPEG: overlays are 1920 px long by default (JPEG, like the input), full on request;
    # the record keeps the photo's size and camera although the photo is decoded at 1/2 or less
    img = tmp_path / "big.jpg"
    write_image(img, np.full((1800, 2400, 3), 120, np.uint8))
    out = tmp_path / "out"
    assert main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == ""  # --quiet: no summary line
    assert read_image(out / "big_overlay.jpg").shape == (1440, 1920, 3)
    record = json.loads((out / "big.json").read_text())
    assert (record["width"], record["height"], record["camera"]["width"]) == (2400, 1800, 2400)
    assert record["camera"]["cx"] == 1199.5
    full = tmp_path / "full"
    assert main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--out", str(full),
                 "--overlay-size", "full"]) == 0
    assert "big.jpg: 0 detections" in capsys.readouterr().out
    assert read_image(full / "big_overlay.jpg").shape == (1800, 2400, 3)
    with pytest.raises(SystemExit):
        main(["detect", str(img), "--model", str(model_path), "--overlay-size", "0"])


def test_detect_gives_what_the_api_gives_with_the_box_detector(tmp_path, capsys):
    """`lightproto detect` runs the whole detector, its SSD stage included, as `Detector.__call__` does.

    ``box_min_score`` 0.05 makes the SSD report boxes on the demo render, so that seeded
    detections (scored by the SSD) are among the answers; a command line that skipped the
    stage would miss them.
    """
    from lightproto.detector import Detector

    image = Path(__file__).resolve().parents[1] / "examples/data/synthnocs/demo/00000/0003_color.png"
    det = Detector.load("default", box_min_score=0.05)
    rgb = read_image(image)
    assert len(det.boxes_2d(rgb, det.features(rgb))) > 0  # the SSD has boxes to seed detections with
    want = [(d.category, round(d.score, 6)) for d in det(image, Camera.from_fov(640, 480, 60.0))]
    out = tmp_path / "all.json"
    assert main(["detect", str(image), "--fov", "60", "--set", "box_min_score=0.05", "--json", str(out),
                 "--quiet"]) == 0
    got = [(d["category"], round(d["score"], 6)) for d in json.loads(out.read_text())[0]["detections"]]
    assert got == want


def test_detect_camera_argument_and_errors(model_path, tmp_path, capsys):
    img = tmp_path / "x.png"
    write_image(img, np.zeros((64, 64, 3), np.uint8))
    assert main(["detect", str(img), "--model", str(model_path), "--camera", "100,100,31.5,31.5"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["camera"]["fx"] == 100.0
    assert main(["detect", str(img), "--model", str(model_path), "--camera", "1,2"]) == 2
    assert "error: --camera must be fx,fy,cx,cy" in capsys.readouterr().err
    assert main(["detect", str(img), "--model", str(tmp_path / "missing.pt")]) == 2
    assert "error:" in capsys.readouterr().err


def test_evaluate_data_oracle_prints_tables_and_writes_results(model_path, tmp_path, capsys):
    root = tmp_path / "ds"
    bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
    write_cuboid_dataset(root, bank, 2, seed=5, camera=CAM)
    code = main(["evaluate", "--data", str(root), "--model", str(model_path), "--oracle", "--format", "json",
                 "--write-results", str(tmp_path / "res")])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"scale_agnostic", "absolute"}
    assert len(list((tmp_path / "res").iterdir())) == 2
    # The written pickles evaluate to the same numbers.
    assert main(["evaluate", "--results", str(tmp_path / "res"), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == report
    assert main(["evaluate", "--results", str(tmp_path / "res"), "--oracle"]) == 2
    assert "needs --data" in capsys.readouterr().err


def test_evaluate_corruption_needs_the_robustness_extra_or_runs(model_path, tmp_path, capsys):
    root = tmp_path / "ds"
    bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
    write_cuboid_sample(root / "0000", bank, np.random.default_rng(1))
    args = ["evaluate", "--data", str(root), "--model", str(model_path), "--corruption", "jpeg_compression"]
    try:
        import imagecorruptions  # noqa: F401
    except ImportError:
        assert main(args) == 2
        assert "imagecorruptions" in capsys.readouterr().err
    else:
        assert main(args) == 0
        assert "NIoU25" in capsys.readouterr().out


def test_set_overrides_detector_options(model_path, tmp_path, capsys, monkeypatch):
    from lightproto.detector import Detector

    img = tmp_path / "x.png"
    write_image(img, np.zeros((64, 64, 3), np.uint8))
    args = ["detect", str(img), "--model", str(model_path), "--fov", "60"]
    loaded = []
    real_load = Detector.load.__func__

    def spy(cls, *a, **kw):
        loaded.append(det := real_load(cls, *a, **kw))
        return det

    monkeypatch.setattr(Detector, "load", classmethod(spy))
    assert main([*args, "--set", "similarity_threshold=0.9", "--set", "categories=mug,bowl",
                 "--set", "cross_category_iou=null", "--set", "solver=colmap"]) == 0
    o = loaded[-1].options
    assert (o.similarity_threshold, o.categories, o.cross_category_iou, o.solver) == (
        0.9, ("mug", "bowl"), None, "colmap"
    )
    assert main([*args, "--set", "solver=colmap", "--solver", "usac", "--set", 'categories=["can"]']) == 0
    assert loaded[-1].options.solver == "usac" and loaded[-1].options.categories == ("can",)
    assert main([*args, "--set", "refine=False"]) == 2
    assert "refine must be True or False" in capsys.readouterr().err
    assert main(["evaluate", "--results", str(tmp_path), "--set", "refine=false"]) == 2
    assert "--set needs --data" in capsys.readouterr().err
    capsys.readouterr()
    assert main([*args, "--set", "not_an_option=1"]) == 2
    assert "error: --set not_an_option: not a detector option" in capsys.readouterr().err
    assert main([*args, "--set", "similarity_threshold"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main([*args, "--set", "similarity_threshold=high"]) == 2
    assert "similarity_threshold" in capsys.readouterr().err


def _one_image_val_split(data_root: Path) -> Path:
    """A ``val`` split of one seeded cuboid scene under ``data_root``; returns the split folder."""
    from lightproto.data.nocs import write_camera_file

    root = data_root / "val"
    bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
    write_cuboid_sample(root / "0000", bank, np.random.default_rng(1))
    write_camera_file(root, CAM)
    return root


def _calibrate_one_image(model_path: Path, tmp_path: Path, out: Path) -> list[str]:
    """``lightproto calibrate`` arguments for t2 0.5 on a fresh one-image val split under ``tmp_path``."""
    _one_image_val_split(tmp_path)
    return ["calibrate", "--model", str(model_path), "--data", str(tmp_path), "--split", "val", "--images", "1",
            "--thresholds", "0.5", "--no-progress", "--out", str(out)]


def test_calibrate_writes_a_model_with_the_chosen_threshold(model_path, tmp_path, capsys):
    from lightproto.detector import Detector

    root = _one_image_val_split(tmp_path)
    out = tmp_path / "calibrated.pt"
    code = main(["calibrate", "--model", str(model_path), "--data", str(tmp_path), "--split", "val", "--images", "1",
                 "--thresholds", "0.5,0.9", "--out", str(out), "--no-progress"])
    assert code == 0
    table = capsys.readouterr().out
    assert "<- chosen" in table and "10deg0.5d" in table
    det = Detector.load(out)
    chosen = det.meta["calibration"]["chosen"]
    table = det.meta["calibration"]["table"]
    assert str(chosen) in table and table[str(chosen)]["10deg0.5d"] == max(r["10deg0.5d"] for r in table.values())
    assert det.options.similarity_threshold == det.options.instance_similarity_threshold == chosen
    assert main(["calibrate", "--model", str(model_path), "--data", str(root), "--split", "0000",
                 "--thresholds", "a,b", "--out", str(tmp_path / "x.pt")]) == 2
    assert "--thresholds" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()


def test_calibrate_set_options_reach_the_calibrated_file(model_path, tmp_path, capsys):
    from lightproto.detector import Detector

    out = tmp_path / "calibrated.pt"
    args = _calibrate_one_image(model_path, tmp_path, out)
    assert main([*args, "--set", "refine_points=mean", "--set", "refine_threshold_cells=1.5"]) == 0
    o = Detector.load(out).options
    assert (o.refine_points, o.refine_threshold_cells, o.similarity_threshold) == ("mean", 1.5, 0.5)
    assert Detector.load(model_path).options.refine_points == "instance"  # the input file is unchanged
    capsys.readouterr()
    assert main([*args[:-1], str(tmp_path / "y.pt"), "--set", "threads=2"]) == 2
    assert "--threads" in capsys.readouterr().err and not (tmp_path / "y.pt").exists()


def test_calibrate_choose_refinement_writes_the_choice(model_path, tmp_path, capsys):
    from lightproto.detector import Detector

    out = tmp_path / "calibrated.pt"
    args = _calibrate_one_image(model_path, tmp_path, out)
    assert main([*args, "--choose-refinement"]) == 0
    assert "9D R,t only" in capsys.readouterr().out
    det = Detector.load(out)
    choice = det.meta["refinement_choice"]["choice"]
    assert set(choice) == set(det.categories) and set(choice.values()) <= {"9d", "9d-rt", "6d"}
    refined = tuple(c for c in det.categories if choice[c] != "6d")
    fixed = tuple(c for c in det.categories if choice[c] == "9d-rt")
    assert det.options.refine_categories == (None if len(refined) in (0, len(det.categories)) else refined)
    assert det.options.refine_fixed_aspect == (fixed or None) and (det.options.refine is None) == (not refined)
    assert main(["calibrate", "--model", str(model_path), "--score-data", f"{tmp_path}::val", "--choose-refinement",
                 "--out", str(tmp_path / "z.pt")]) == 2
    assert "--choose-refinement needs --data" in capsys.readouterr().err
