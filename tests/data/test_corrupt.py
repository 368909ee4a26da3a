"""Tests of lightproto.data.corrupt: the OpenCV contrib build, the install recipe, argument checks and,
where the optional imagecorruptions package is installed, the corruptions themselves."""

from __future__ import annotations

import configparser
import importlib.metadata
import importlib.resources
import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest

from lightproto.data.corrupt import (
    CORRUPTIONS,
    IMAGECORRUPTIONS_DISTRIBUTION,
    IMAGECORRUPTIONS_VERSION,
    INSTALL_RECIPE,
    MIN_IMAGE_SIZE,
    ROBUSTNESS_REQUIREMENTS,
    DependencyError,
    check_opencv_contrib,
    corrupt,
    corruption_names,
    require_imagecorruptions,
)
from lightproto.errors import InputError, LightprotoError

REPO = Path(__file__).resolve().parents[2]
HAVE_IC = importlib.util.find_spec("imagecorruptions") is not None
RANDOM = ("speckle_noise", "gaussian_noise", "elastic_transform", "frost", "fog")
DETERMINISTIC = ("gaussian_blur", "defocus_blur", "jpeg_compression")


def _image(h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    """A textured RGB image (smooth gradient + noise), so blurs and JPEG change it."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 / w, yy * 255 / h, (xx + yy) * 127 / (h + w)], axis=-1)
    return np.clip(base + rng.normal(0, 30, (h, w, 3)), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- always run: the OpenCV build


def test_opencv_contrib_build_intact():
    # The frozen features use DAISY from the contrib build; another OpenCV wheel (opencv-python, which
    # imagecorruptions declares) would replace it and leave cv2.xfeatures2d an empty namespace.
    assert callable(getattr(cv2.xfeatures2d, "DAISY_create", None))
    assert cv2.xfeatures2d.DAISY_create() is not None
    check_opencv_contrib()


def test_opencv_only_contrib_wheel_installed():
    # The recipe installs imagecorruptions with --no-deps, so no second wheel owns the cv2 files.
    others = []
    for name in ("opencv-python", "opencv-python-headless", "opencv-contrib-python"):
        try:
            others.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    assert others == [], f"another OpenCV wheel shares the cv2 module: {others}"
    assert importlib.metadata.version("opencv-contrib-python-headless")


def test_check_opencv_contrib_rejects_module_without_contrib():
    with pytest.raises(DependencyError, match="not the OpenCV contrib build") as info:
        check_opencv_contrib(ModuleType("cv2"))
    message = str(info.value)
    assert "pip install --force-reinstall --no-deps opencv-contrib-python-headless" in message
    assert "no cv2.xfeatures2d" in message
    assert "opencv-contrib-python-headless " in message.split("installed OpenCV wheels:")[1]  # the real list


def test_check_opencv_contrib_rejects_stub_namespace_left_by_overwrite():
    # What `pip install opencv-python` after the contrib wheel leaves (measured with 5.1.0.95): cv2
    # imports, cv2.xfeatures2d is a namespace package of .pyi stubs, DAISY_create is missing.
    fake = ModuleType("cv2")
    fake.__version__ = "5.1.0"
    fake.xfeatures2d = ModuleType("cv2.xfeatures2d")
    with pytest.raises(DependencyError, match="has no DAISY_create") as info:
        check_opencv_contrib(fake)
    assert "OpenCV 5.1.0" in str(info.value)


def test_check_opencv_contrib_names_incomplete_module():
    # After `pip uninstall opencv-python` (following a forced contrib reinstall) cv2 has no binary at all.
    with pytest.raises(DependencyError, match="no __version__"):
        check_opencv_contrib(ModuleType("cv2"))


def test_dependency_error_is_lightproto_and_import_error():
    assert issubclass(DependencyError, LightprotoError)
    assert issubclass(DependencyError, ImportError)
    assert not issubclass(DependencyError, InputError)


# ---------------------------------------------------------------- always run: the missing package


def _assert_recipe(message: str) -> None:
    assert f"pip install --no-deps {IMAGECORRUPTIONS_DISTRIBUTION}=={IMAGECORRUPTIONS_VERSION}" in message
    assert 'pip install -e ".[robustness]"' in message
    for requirement in ROBUSTNESS_REQUIREMENTS:
        assert f'"{requirement}"' in message
    assert "opencv-python" in message  # says why --no-deps


def test_require_imagecorruptions_missing_module_gives_recipe():
    with pytest.raises(DependencyError, match="lightproto_no_such_module_4f1c") as info:
        require_imagecorruptions("lightproto_no_such_module_4f1c")
    _assert_recipe(str(info.value))
    assert isinstance(info.value.__cause__, ModuleNotFoundError)


def test_require_imagecorruptions_when_import_fails(monkeypatch):
    # A None entry in sys.modules makes `import imagecorruptions` raise ImportError, installed or not.
    monkeypatch.setitem(sys.modules, "imagecorruptions", None)
    with pytest.raises(DependencyError, match="imagecorruptions") as info:
        require_imagecorruptions()
    _assert_recipe(str(info.value))
    with pytest.raises(DependencyError, match="--no-deps"):
        corrupt(_image(), "fog")


@pytest.mark.skipif(HAVE_IC, reason="imagecorruptions is installed here")
def test_require_imagecorruptions_absent_package():
    with pytest.raises(DependencyError) as info:
        require_imagecorruptions()
    _assert_recipe(str(info.value))
    with pytest.raises(ImportError, match="robustness"):
        corrupt(_image(), "gaussian_noise")


def test_module_imports_without_imagecorruptions():
    code = (
        "import sys; sys.modules['imagecorruptions'] = None\n"
        "import lightproto.data.corrupt as c\n"
        "assert len(c.CORRUPTIONS) == 8\n"
        "try:\n"
        "    c.corrupt(__import__('numpy').zeros((40, 40, 3), 'uint8'), 'fog')\n"
        "except c.DependencyError as e:\n"
        "    print('missing:', 'imagecorruptions-imaug' in str(e))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "missing: True"


def test_require_imagecorruptions_rejects_bad_module_name():
    for bad in ("", None, 3):
        with pytest.raises(InputError, match="module"):
            require_imagecorruptions(bad)  # type: ignore[arg-type]


def test_install_recipe_keeps_opencv_python_out():
    # imagecorruptions(-imaug) requires opencv-python; the extra must list its other dependencies only.
    assert not any("opencv" in r.lower() or "imagecorruptions" in r.lower() for r in ROBUSTNESS_REQUIREMENTS)
    assert "--no-deps" in INSTALL_RECIPE


def test_setup_cfg_robustness_extra_matches_recipe():
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    if not cfg.has_option("options.extras_require", "robustness"):
        pytest.skip("setup.cfg has no robustness extra yet")
    listed = [r.strip() for r in cfg.get("options.extras_require", "robustness").splitlines() if r.strip()]
    assert sorted(r.replace(" ", "") for r in listed) == sorted(ROBUSTNESS_REQUIREMENTS)


# ---------------------------------------------------------------- always run: names and argument checks


def test_corruptions_are_the_papers_eight():
    assert CORRUPTIONS == (
        "speckle_noise", "gaussian_noise", "gaussian_blur", "defocus_blur",
        "jpeg_compression", "elastic_transform", "frost", "fog",
    )


def test_corruption_names_resolves_specs():
    assert corruption_names("all") == CORRUPTIONS
    assert corruption_names("fog") == ("fog",)
    assert corruption_names("frost, fog,frost") == ("frost", "fog")
    for bad in ("snow", "", "fog,", "FOG", "all,fog"):
        with pytest.raises(InputError, match="name must be one of"):
            corruption_names(bad)
    with pytest.raises(InputError, match="corruption"):
        corruption_names(None)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["snow", "", "Fog", "glass_blur", None, 3])
def test_corrupt_rejects_bad_name(name):
    with pytest.raises(InputError, match="name must be one of speckle_noise"):
        corrupt(_image(), name)


@pytest.mark.parametrize("severity", [0, 6, -1, 2.5, True, "3", float("nan"), None])
def test_corrupt_rejects_bad_severity(severity):
    with pytest.raises(InputError, match="severity"):
        corrupt(_image(), "fog", severity=severity)


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, "0", True])
def test_corrupt_rejects_bad_seed(seed):
    with pytest.raises(InputError, match="seed"):
        corrupt(_image(), "fog", seed=seed)


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((48, 64, 3), np.float32), "uint8"),
        (np.zeros((48, 64), np.uint8), "grayscale"),
        (np.zeros((48, 64, 4), np.uint8), "alpha"),
        (np.zeros((MIN_IMAGE_SIZE - 1, 64, 3), np.uint8), "at least 32x32"),
        (np.zeros((48, MIN_IMAGE_SIZE - 1, 3), np.uint8), "at least 32x32"),
        ([[0, 0, 0]], "numpy array"),
    ],
)
def test_corrupt_rejects_bad_image(image, match):
    with pytest.raises(InputError, match=f"image.*{match}"):
        corrupt(image, "gaussian_noise")


# ---------------------------------------------------------------- with the package installed

needs_ic = pytest.mark.skipif(not HAVE_IC, reason="imagecorruptions (robustness extra) is not installed")


@needs_ic
def test_require_imagecorruptions_returns_module_and_contrib_survives():
    ic = pytest.importorskip("imagecorruptions")
    assert require_imagecorruptions() is ic
    assert importlib.metadata.version(IMAGECORRUPTIONS_DISTRIBUTION)
    cv2.xfeatures2d.DAISY_create()  # importing the package's cv2 use did not swap the build


@needs_ic
@pytest.mark.parametrize("name", CORRUPTIONS)
def test_corrupt_each_keeps_size_and_changes_image(name):
    pytest.importorskip("imagecorruptions")
    img = _image()
    before = img.copy()
    out = corrupt(img, name, severity=3, seed=7)
    assert out.shape == img.shape and out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(img, before)  # input untouched
    assert np.abs(out.astype(int) - img.astype(int)).mean() > 1.0


@needs_ic
@pytest.mark.parametrize("name", CORRUPTIONS)
def test_corrupt_is_deterministic_for_a_seed(name):
    pytest.importorskip("imagecorruptions")
    img = _image(seed=1)
    a = corrupt(img, name, seed=11)
    b = corrupt(img, name, seed=11)
    np.testing.assert_array_equal(a, b)
    c = corrupt(img, name, seed=12)
    if name in RANDOM:
        assert not np.array_equal(a, c)
    else:  # blurs and JPEG draw nothing: the seed does not matter
        assert name in DETERMINISTIC
        np.testing.assert_array_equal(a, c)


@needs_ic
def test_corrupt_restores_global_rng_state():
    pytest.importorskip("imagecorruptions")
    np.random.seed(123)
    expected = np.random.random(4)
    np.random.seed(123)
    for name in CORRUPTIONS:
        corrupt(_image(), name, seed=5)
    np.testing.assert_array_equal(np.random.random(4), expected)


@needs_ic
def test_corrupt_gaussian_and_speckle_noise_known_answers():
    # Hendrycks' formulas with the severity-3 scales (0.18, 0.35), drawn from RandomState(seed):
    # this pins the severity table, the seed semantics and the truncation to uint8.
    pytest.importorskip("imagecorruptions")
    img = _image(40, 56, seed=3)
    x = img / 255.0
    noise = np.random.RandomState(9).normal(size=img.shape, scale=0.18)
    np.testing.assert_array_equal(corrupt(img, "gaussian_noise", 3, seed=9), np.uint8(np.clip(x + noise, 0, 1) * 255))
    noise = np.random.RandomState(9).normal(size=img.shape, scale=0.35)
    expected = np.uint8(np.clip(x + x * noise, 0, 1) * 255)
    np.testing.assert_array_equal(corrupt(img, "speckle_noise", 3, seed=9), expected)


@needs_ic
def test_corrupt_severity_orders_strength():
    pytest.importorskip("imagecorruptions")
    img = _image()
    for name in ("gaussian_noise", "gaussian_blur"):
        drops = [np.abs(corrupt(img, name, s, seed=0).astype(int) - img.astype(int)).mean() for s in (1, 3, 5)]
        assert drops[0] < drops[1] < drops[2], (name, drops)


@needs_ic
def test_frost_images_ship_and_load():
    pytest.importorskip("imagecorruptions")
    folder = importlib.resources.files("imagecorruptions") / "frost"
    files = sorted(p.name for p in folder.iterdir() if p.name.endswith((".png", ".jpg")))
    assert files == [f"frost{i}.{'png' if i <= 3 else 'jpg'}" for i in range(1, 7)]
    for name in files:
        with importlib.resources.as_file(folder / name) as path:
            frost = cv2.imread(str(path))
        assert frost is not None and frost.ndim == 3 and frost.shape[2] == 3 and min(frost.shape[:2]) >= 200


@needs_ic
def test_corrupt_full_size_image_all_eight():
    pytest.importorskip("imagecorruptions")
    img = _image(480, 640, seed=2)
    for name in CORRUPTIONS:
        assert corrupt(img, name, severity=3, seed=0).shape == (480, 640, 3)
