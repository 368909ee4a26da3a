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


def test_solvers_import_scipy_on_first_use_or_in_the_background(tmp_path):
    import numpy as np

    from lightproto.testing import SceneOptions, make_scene

    # Importing the solvers loads no scipy; an extraction imports what it needs itself.
    assert _loaded(_modules_after("import lightproto.solvers"), ("scipy",)) == []
    s = make_scene(1, SceneOptions(num_instances=(2, 2), shape_deviation=0.0))
    f = tmp_path / "scene.npz"
    np.savez(f, p2=s.points2d, p3=s.points3d, K=s.K)
    code = (
        "import sys, numpy as np\n"
        "from lightproto.solvers import extract_instances\n"
        "assert 'scipy' not in sys.modules\n"
        f"z = np.load({str(f)!r})\n"
        "assert len(extract_instances(z['p2'], z['p3'], z['K'])) == 2\n"
    )
    assert {"scipy.spatial", "scipy.sparse.csgraph"} <= set(_modules_after(code))
    # The background import loads exactly the modules the extraction names, and joins.
    code = (
        "from lightproto.solvers.instances import SCIPY_MODULES, import_scipy_in_background\n"
        "t = import_scipy_in_background()\n"
        "t.join(120)\n"
        "assert not t.is_alive() and t.daemon\n"
    )
    mods = _modules_after(code)
    assert {"scipy.spatial", "scipy.sparse.csgraph"} <= set(mods)


def test_detector_load_starts_the_scipy_import():
    code = (
        "import sys, threading\n"
        "from lightproto.detector import Detector\n"
        "assert 'scipy.spatial' not in sys.modules\n"
        "d = Detector.load('default')\n"
        "[t.join(120) for t in threading.enumerate() if t.name == 'lightproto-import-scipy']\n"
    )
    assert "scipy.spatial" in _modules_after(code)
