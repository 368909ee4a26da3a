"""The example scripts run as written on the shipped data with the shipped default model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

# Each runs a subprocess with the shipped model (seconds each): `pytest -m "not slow"` skips them.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(args, cwd):
    out = subprocess.run([sys.executable, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_detect_phone_image_example(tmp_path):
    stdout = _run([EXAMPLES / "detect_phone_image.py", "--out", tmp_path / "out"], tmp_path)
    assert "0003_color.png: 640x480" in stdout
    records = json.loads((tmp_path / "out" / "0003_color.json").read_text())
    assert isinstance(records, list)
    assert (tmp_path / "out" / "0003_color_overlay.png").read_bytes()[:4] == b"\x89PNG"


def test_embed_in_app_example(tmp_path):
    stdout = _run([EXAMPLES / "embed_in_app.py", "--threads", "1"], tmp_path)
    assert "4 frames, median" in stdout


def test_evaluate_real275_example_on_shipped_synthnocs(tmp_path):
    stdout = _run([EXAMPLES / "evaluate_real275.py", "--results", tmp_path / "res"], tmp_path)
    assert "NIoU25" in stdout and "4 images" in stdout
    assert len(list((tmp_path / "res").glob("results_*.pkl"))) == 4


@pytest.mark.parametrize("flag", ["--oracle"])
def test_evaluate_real275_example_oracle(tmp_path, flag):
    stdout = _run([EXAMPLES / "evaluate_real275.py", flag, "--results", tmp_path / "res"], tmp_path)
    assert "NIoU50" in stdout


def test_default_detect_on_shipped_example_image():
    # The README picture: among every candidate (min_score 0) the default model finds the bottle
    # and the large can of 0003, each at its ground-truth object's place in the image; with its
    # default min_score (0.5, calibrated probabilities) it keeps the bottle, at the same place.
    import numpy as np

    from lightproto import detect
    from lightproto.data import NOCSDataset

    ds = NOCSDataset(EXAMPLES / "data" / "synthnocs", split="demo")
    sample = next(s for s in ds if s.path.endswith("0003"))
    candidates = detect(sample.image, sample.camera, min_score=0.0)
    kept = detect(sample.image, sample.camera)
    for dets in (candidates, kept):
        assert [d.score for d in dets] == sorted((d.score for d in dets), reverse=True)
        for d in dets:
            assert 0.0 <= d.score <= 1.0 and np.isfinite(d.translation).all() and d.size.shape == (3,)
    assert all(d.score >= 0.5 for d in kept) and len(kept) < len(candidates)
    K = sample.camera.K

    def centre_px(t):
        return (K @ t)[:2] / t[2]

    for dets, categories in ((candidates, ("bottle", "can")), (kept, ("bottle",))):
        for category in categories:
            truth = [centre_px(t) for c, t in zip(sample.categories, sample.translations, strict=True)
                     if c == category]
            found = [d for d in dets if d.category == category]
            assert found, f"no {category} in {[d.category for d in dets]}"
            best = min(float(np.linalg.norm(centre_px(d.translation) - g)) for d in found for g in truth)
            assert best < 20.0, (category, best)  # px, in a 640x480 image


def test_pose_my_boxes_example(tmp_path):
    # The shipped image's five ground-truth boxes each get an answer; the mug's pose is right.
    stdout = _run([EXAMPLES / "pose_my_boxes.py"], tmp_path)
    lines = [line for line in stdout.splitlines() if " box [" in line]
    assert len(lines) == 5
    mug = next(line for line in lines if line.startswith("mug"))
    assert float(mug.split("rotation ")[-1].split(" deg")[0]) < 10.0
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"box": [84, 144, 176, 251], "category": "mug", "score": 0.9}]))
    image = EXAMPLES / "data" / "synthnocs" / "demo" / "00000" / "0003_color.png"
    mine = _run([EXAMPLES / "pose_my_boxes.py", "--image", image, "--boxes", boxes, "--fov", "57"], tmp_path)
    assert mine.startswith("mug     box [84, 144, 176, 251]: score 0.90")
