"""Cold start: what importing lightproto and detecting once load (each in a fresh interpreter)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "scipy", "matplotlib", "sklearn", "skimage", "pycolmap", "PIL")
NEVER_FOR_DETECTION = ("scipy.optimize", "scipy.ndimage", "matplotlib", "sklearn", "skimage", "pycolmap")


def _modules_after(code: str) -> list[str]:
    """Top-level and dotted module names in sys.modules after running ``code`` in a fresh interpreter."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))\n"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _loaded(modules: list[str], names: tuple[str, ...]) -> list[str]:
    return sorted({n for n in names for m in modules if m == n or m.startswith(n + ".")})


def test_import_lightproto_loads_nothing_heavy():
    assert _loaded(_modules_after("import lightproto"), HEAVY) == []


def test_from_lightproto_import_detect_loads_no_optimiser_or_plotting():
    mods = _modules_after("from lightproto import detect, Detector")
    assert _loaded(mods, NEVER_FOR_DETECTION + ("scipy",)) == []


@pytest.mark.slow
def test_a_detection_loads_no_optimiser_or_plotting():
    code = (
        "from lightproto import Camera, detect\n"
        "detect('examples/data/synthnocs/demo/00000/0000_color.png', Camera(591.0, 590.2, 322.5, 244.1, 640, 480))\n"
    )
    assert _loaded(_modules_after(code), NEVER_FOR_DETECTION) == []


def test_lightproto_solve_never_imports_torch(tmp_path):
    import numpy as np

    from lightproto.testing import SceneOptions, make_scene

    scene = make_scene(11, SceneOptions(num_instances=(1, 1), shape_deviation=0.1))
    f = tmp_path / "mine.npz"
    np.savez(f, points2d=scene.points2d, points3d=scene.points3d, K=scene.K)
    args = ["solve", str(f), "--json", str(tmp_path / "o.json")]
    code = f"from lightproto.cli import main\nassert main({args!r}) == 0"
    assert _loaded(_modules_after(code), ("torch", "lightproto.features", "lightproto.detector")) == []
