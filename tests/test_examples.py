"""The example scripts run as written on the shipped data with the shipped default model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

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
    import numpy as np

    from lightproto import Camera, detect
    from lightproto.imageio import read_image

    img = read_image(EXAMPLES / "data" / "synthnocs" / "demo" / "00000" / "0003_color.png")
    dets = detect(img, Camera(591.0125, 590.16775, 322.525, 244.11084))
    assert isinstance(dets, list)
    for d in dets:
        assert 0.0 <= d.score <= 1.0 and np.isfinite(d.translation).all() and d.size.shape == (3,)
    assert [d.score for d in dets] == sorted((d.score for d in dets), reverse=True)
