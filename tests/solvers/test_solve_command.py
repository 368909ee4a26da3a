"""`lightproto solve FILE.npz` and the solver example, run as a user would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lightproto.cli import main
from lightproto.testing import SceneOptions, make_scene, match_poses

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scene():
    return make_scene(11, SceneOptions(num_instances=(2, 2), shape_deviation=0.1, outlier_ratio=(0.4, 0.4)))


def test_solve_command_writes_json(tmp_path, scene, capsys):
    f = tmp_path / "mine.npz"
    np.savez(f, points2d=scene.points2d, points3d=scene.points3d, K=scene.K)
    out = tmp_path / "out.json"
    assert main(["solve", str(f), "--json", str(out)]) == 0
    records = json.loads(out.read_text())
    assert len(records) == 2
    assert {"rotation", "translation", "deformation", "num_inliers", "score", "refined"} <= set(records[0])
    m = match_poses([np.array(r["rotation"]) for r in records], [np.array(r["translation"]) for r in records], scene)
    assert m.recall == 1.0 and m.num_false_positives == 0
    assert all(r["refined"] for r in records)
    assert "2 instance(s)" in capsys.readouterr().out


def test_solve_command_bad_files_exit_2(tmp_path, capsys):
    assert main(["solve", str(tmp_path / "missing.npz")]) == 2
    assert "error: file must be an existing .npz file" in capsys.readouterr().err
    f = tmp_path / "partial.npz"
    np.savez(f, points2d=np.zeros((3, 2)))
    assert main(["solve", str(f)]) == 2
    assert "must contain points2d, points3d, K" in capsys.readouterr().err
    g = tmp_path / "shape.npz"
    np.savez(g, points2d=np.zeros((3, 3)), points3d=np.zeros((3, 3)), K=np.eye(3))
    assert main(["solve", str(g)]) == 2
    assert "points2d must be (N, 2)" in capsys.readouterr().err
    h = tmp_path / "text.npz"
    h.write_text("not an archive")
    assert main(["solve", str(h)]) == 2
    assert "error: file must be an .npz archive" in capsys.readouterr().err


def test_example_runs_as_written():
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "solve_my_correspondences.py")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert "3 instance(s) recovered" in out.stdout
    assert "recall 1.00, false positives 0" in out.stdout


def test_example_reads_user_npz(tmp_path, scene):
    f = tmp_path / "mine.npz"
    np.savez(f, points2d=scene.points2d, points3d=scene.points3d, K=scene.K)
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "solve_my_correspondences.py"), "--input", str(f)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert "2 instance(s) recovered" in out.stdout


def test_console_script_exit_keeps_output_files_and_exit_code(tmp_path, scene):
    """The console entry point ends with os._exit: output flushed, files complete, atexit run, code kept."""
    f = tmp_path / "mine.npz"
    np.savez(f, points2d=scene.points2d, points3d=scene.points3d, K=scene.K)
    program = (
        "import atexit, sys\n"
        "from lightproto.cli import console_main\n"
        "import os\n"
        "atexit.register(lambda: print('atexit ran', os.environ.get('OMP_WAIT_POLICY'), file=sys.stderr))\n"
        "sys.argv = ['lightproto'] + sys.argv[1:]\n"
        "console_main()\n"
    )
    out_json = tmp_path / "out.json"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    ok = subprocess.run([sys.executable, "-c", program, "solve", str(f), "--json", str(out_json)],
                        capture_output=True, text=True, timeout=120, env=env)
    assert ok.returncode == 0, ok.stderr
    assert "2 instance(s)" in ok.stdout and "atexit ran PASSIVE" in ok.stderr  # the default it sets
    assert len(json.loads(out_json.read_text())) == 2
    bad = subprocess.run([sys.executable, "-c", program, "solve", str(tmp_path / "missing.npz")],
                         capture_output=True, text=True, timeout=120, env={**env, "OMP_WAIT_POLICY": "ACTIVE"})
    assert bad.returncode == 2
    assert "error: file must be an existing .npz file" in bad.stderr
    assert "atexit ran ACTIVE" in bad.stderr  # a user's own setting is kept
