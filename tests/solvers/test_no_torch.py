"""lightproto.solvers must work for users who never install or import torch."""

from __future__ import annotations

import subprocess
import sys


def test_import_solvers_does_not_import_torch_or_features():
    code = (
        "import sys, numpy as np\n"
        "import lightproto.solvers as s\n"
        "from lightproto.testing import SceneOptions, make_scene\n"
        "sc = make_scene(0, SceneOptions(num_instances=(1, 1), shape_deviation=0.0))\n"
        "h = s.extract_instances(sc.points2d, sc.points3d, sc.K)\n"
        "s.refine_9d(sc.points2d, sc.points3d, sc.K, h[0].rotation, h[0].translation)\n"
        "s.get_solver('colmap').estimate(sc.points2d, sc.points3d, sc.K)\n"
        "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith(('torch.', 'lightproto.features')))\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
