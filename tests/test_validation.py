"""Known answers for every helper of :mod:`lightproto.validation`, and a guard against copies of them."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import lightproto.errors as errors
import lightproto.validation as v
from lightproto.camera import Camera
from lightproto.errors import InputError

PACKAGE_DIR = Path(v.__file__).resolve().parent


def refuses(message: str):
    """``pytest.raises`` for an InputError whose message is exactly ``message``."""
    return pytest.raises(InputError, match="^" + re.escape(message) + "$")


# ----------------------------------------------------------------------------- scalars and options


def test_check_range_accepts_the_interval_and_its_closed_ends():
    for value in (0, 0.5, 1, np.float32(0.25), np.int64(1)):
        assert v.check_range("p", value, 0, 1) is None
    v.check_range("n", 3.0, 1, None, integer=True)


@pytest.mark.parametrize(
    ("kwargs", "value", "message"),
    [
        ({"low": 0.0, "high": 1.0, "low_open": True, "high_open": True}, 1.0, "p must be in (0.0, 1.0), got 1.0"),
        ({"low": 0.0, "high": 1.0, "low_open": True}, 0.0, "p must be in (0.0, 1.0], got 0.0"),
        ({"low": 1, "integer": True}, 2.5, "p must be an integer in [1, inf], got 2.5"),
        ({"low": 1}, True, "p must be a number in [1, inf], got bool"),
        ({"high": 1}, "0.5", "p must be a number in [-inf, 1], got str"),
        ({"low": 0}, float("nan"), "p must be in [0, inf], got nan"),
    ],
)
def test_check_range_refuses_with_the_interval(kwargs, value, message):
    with refuses(message):
        v.check_range("p", value, **kwargs)


def test_check_count_takes_none_only_when_optional():
    v.check_count("threads", None, optional=True)
    v.check_count("threads", 4)
    v.check_count("min_points", 4, low=4)
    with refuses("threads must be a number in [1, inf], got NoneType"):
        v.check_count("threads", None)
    with refuses("min_points must be in [4, inf], got 3"):
        v.check_count("min_points", 3, low=4)


def test_check_bool_takes_only_python_bools():
    v.check_bool("flag", False)
    for value, kind in ((1, "int"), (np.True_, "bool"), ("yes", "str"), (None, "NoneType")):
        with refuses(f"flag must be a bool, got {kind}"):
            v.check_bool("flag", value)


def test_check_choice_lists_the_choices():
    v.check_choice("mode", "b", ("a", "b"))
    v.check_choice("stride", 8, [4, 8])
    v.check_choice("solver", "usac", {"usac": 1, "colmap": 2})  # the keys of a mapping
    with refuses("mode must be one of 'a', 'b', got 'c'"):
        v.check_choice("mode", "c", ("a", "b"))
    with refuses("mode must be one of 'a', 'b', got list of length 1"):
        v.check_choice("mode", ["a"], ("a", "b"))
    with refuses("mode must be one of 'a', 'b', got float64 array of shape (2,)"):
        v.check_choice("mode", np.zeros(2), ("a", "b"))


def test_check_choice_does_not_take_true_for_one():
    with refuses("stride must be one of 1, 2, got True"):
        v.check_choice("stride", True, (1, 2))
    v.check_choice("flag", True, (True, False))


@dataclasses.dataclass(frozen=True)
class _Options:
    tries: int = 3


@dataclasses.dataclass(frozen=True)
class _ExactOptions:
    tries: int = 3


def test_as_options_defaults_none_and_keeps_an_instance():
    assert v.as_options(None, _Options) == _Options()
    given = _Options(tries=5)
    assert v.as_options(given, _Options) is given
    with refuses("options must be a _Options, got dict"):
        v.as_options({"tries": 5}, _Options)
    with refuses("stage must be a _Options, got _ExactOptions"):
        v.as_options(_ExactOptions(), _Options, "stage")


# ----------------------------------------------------------------------------- sizes and paths


def test_check_height_width_wants_two_positive_ints():
    v.check_height_width("input_size", (224, np.int64(320)))
    v.check_height_width("input_size", [1, 1])
    for bad in ((224,), (224, 0), (224, 224.0), (True, 2), "224x224", None):
        with refuses(f"input_size must be (H, W), two positive integers, got {bad!r}"):
            v.check_height_width("input_size", bad)


def test_as_width_height_converts_integral_numbers():
    assert v.as_width_height((640, 480.0), "size") == (640, 480)
    assert v.as_width_height(np.array([3, 2]), "size") == (3, 2)
    assert all(type(x) is int for x in v.as_width_height((np.int32(4), 5), "size"))
    with refuses("size must be (width, height) in pixels, got int"):
        v.as_width_height(640, "size")
    with refuses("size[1] (height) must be in [1, inf], got 0"):
        v.as_width_height((640, 0), "size")
    with refuses("size[0] (width) must be an integer in [1, inf], got 1.5"):
        v.as_width_height((1.5, 2), "size")


def test_as_path_takes_str_and_pathlike(tmp_path):
    assert v.as_path("a/b.png") == Path("a/b.png")
    assert v.as_path(tmp_path) == tmp_path
    with refuses("json must be a file path (str or os.PathLike), got bytes"):
        v.as_path(b"a.json", "json")


# ----------------------------------------------------------------------------- arrays


def test_as_points_converts_and_shapes_the_empty_array():
    p = v.as_points([[1, 2], [3, 4]], "points2d", 2)
    assert p.dtype == np.float64 and p.flags.c_contiguous and p.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert v.as_points([], "points3d", 3).shape == (0, 3)
    assert v.as_points(np.zeros((0, 5)), "points3d", 3).shape == (0, 3)


@pytest.mark.parametrize(
    ("x", "kwargs", "message"),
    [
        ([[1, 2, 3]], {}, "p must be (N, 2) float, got shape (1, 3)"),
        ([[1, 2]], {"min_count": 2}, "p must have at least 2 rows, got 1"),
        ([[1, np.nan], [np.inf, 0], [0, 0]], {}, "p must be finite, got 2 rows with NaN or inf"),
        ([["a", "b"]], {}, "p must be an (N, 2) numeric array, got list of length 1"),
    ],
)
def test_as_points_refuses(x, kwargs, message):
    with refuses(message):
        v.as_points(x, "p", 2, **kwargs)


def test_as_finite_array_checks_shape_finiteness_and_sign():
    assert v.as_finite_array([[1, 2, 3]], "t", (1, 3)).dtype == np.float64
    assert v.as_finite_array([], "t", (0, 3)).shape == (0, 3)
    assert v.as_finite_array(np.zeros(0), "s", (0,), positive=True).shape == (0,)
    with refuses("t must be a float array of shape (2, 3), got shape (3,)"):
        v.as_finite_array([1, 2, 3], "t", (2, 3))
    with refuses("t must be a float array of shape (1,), got list of length 1"):
        v.as_finite_array(["x"], "t", (1,))
    with refuses("t must be finite, got NaN or inf"):
        v.as_finite_array([np.inf], "t", (1,))
    with refuses("s must be > 0, got minimum -0.5"):
        v.as_finite_array([1.0, -0.5], "s", (2,), positive=True)


def test_as_size_takes_three_positive_numbers_in_any_shape():
    assert v.as_size([[0.1, 0.2, 0.3]], "size").tolist() == [0.1, 0.2, 0.3]
    with refuses("size must be 3 positive finite numbers (x, y, z), got [0.1, 0.0, 0.3]"):
        v.as_size([0.1, 0, 0.3], "size")
    with refuses("size must be 3 positive finite numbers (x, y, z), got [1.0, 2.0]"):
        v.as_size([1.0, 2.0], "size")
    with refuses("size must be 3 positive numbers (x, y, z), got str"):
        v.as_size("big", "size")


def test_as_int_array_dtype_length_range_and_scalars():
    a = v.as_int_array(np.array([1, 2], np.uint8), "ids", 0, 5, n=2)
    assert a.dtype == np.int64 and a.tolist() == [1, 2]
    assert v.as_int_array(np.zeros((0, 4)), "ids").shape == (0,)  # an empty array of any shape and dtype
    assert v.as_int_array(3, "ids", allow_scalar=True).tolist() == [3]
    with refuses("ids must be a 1-D integer array, got int64 array of shape ()"):
        v.as_int_array(3, "ids")
    with refuses("ids must be a 1-D integer array, got float64 array of shape (2,)"):
        v.as_int_array([1.0, 2.0], "ids")
    with refuses("ids must have 3 entries, got 2"):
        v.as_int_array([1, 2], "ids", n=3)
    with refuses("ids must be integers in [0, 5], got values [-1, 6]"):
        v.as_int_array([6, -1, 6], "ids", 0, 5)
    with refuses("ids must be integers in [-inf, 2], got values [3]"):
        v.as_int_array([3], "ids", high=2)


def test_as_flags_broadcasts_one_bool():
    assert v.as_flags(False, "sym", 3).tolist() == [False, False, False]
    assert v.as_flags(np.array([True, False]), "sym", 2).tolist() == [True, False]
    with refuses("sym must be a bool or an (N,) bool array, got int"):
        v.as_flags(1, "sym", 1)
    with refuses("sym must be a bool or an (3,) bool array, got shape (2,)"):
        v.as_flags([True, False], "sym", 3)


def test_as_boxes_refuses_inverted_and_non_finite_boxes_by_index():
    assert v.as_boxes([[0, 0, 0, 0], [1, 2, 3, 4]], "b").shape == (2, 4)
    assert v.as_boxes(np.zeros((0, 4)), "b").shape == (0, 4)
    with refuses("b must be (N, 4) boxes [x0, y0, x1, y1], got shape (4,)"):
        v.as_boxes([0, 0, 1, 1], "b")
    with refuses("b must be finite with x0 <= x1 and y0 <= y1, got b[1] = [2.0, 0.0, 1.0, 1.0]"):
        v.as_boxes([[0, 0, 1, 1], [2, 0, 1, 1]], "b")
    with refuses("b must be finite with x0 <= x1 and y0 <= y1, got b[0] = [0.0, nan, 1.0, 1.0]"):
        v.as_boxes([[0, np.nan, 1, 1]], "b")


# ----------------------------------------------------------------------------- images and cameras


def test_as_image_returns_the_same_array_and_says_how_to_fix_others():
    img = np.zeros((8, 9, 3), np.uint8)
    assert v.as_image(img) is img
    with pytest.raises(InputError, match=r"^image must be HxWx3 uint8 RGB, got grayscale .*np\.repeat"):
        v.as_image(np.zeros((8, 8), np.uint8))
    with pytest.raises(InputError, match=r"drop the alpha channel"):
        v.as_image(np.zeros((8, 8, 4), np.uint8))
    with pytest.raises(InputError, match=r"convert floats in \[0, 1\]"):
        v.as_image(np.zeros((8, 8, 3), np.float32))
    with refuses("photo must be at least 8x8 pixels, got 9x7"):
        v.as_image(np.zeros((7, 9, 3), np.uint8), "photo")
    with refuses("image must be an HxWx3 uint8 RGB numpy array, got list of length 0"):
        v.as_image([])


K = [[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]


def test_as_K_takes_a_matrix_or_a_camera():
    assert v.as_K(K).tolist() == K
    cam = Camera.from_K(np.array(K), width=640, height=480)
    assert v.as_K(cam).tolist() == K
    skewed = [[500.0, 2.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]
    assert v.as_K(skewed, allow_skew=True)[0, 1] == 2.0
    with refuses("K must have zero skew (K[0, 1] = 0), got K[0, 1] = 2.0"):
        v.as_K(skewed)
    with refuses("K must be (3, 3), got shape (2, 3)"):
        v.as_K(K[:2])
    with refuses("K must have positive focal lengths, got fx=-500.0, fy=400.0"):
        v.as_K([[-500.0, 0, 320], [0, 400, 240], [0, 0, 1]])
    with pytest.raises(InputError, match=r"^K must be upper triangular with K\[2\] = \(0, 0, 1\)"):
        v.as_K([[500.0, 0, 320], [0, 400, 240], [0, 0, 2]])


# ----------------------------------------------------------------------------- rotations


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_as_rotation_accepts_rotations_and_refuses_reflections():
    assert np.allclose(v.as_rotation(_rot_z(0.3)), _rot_z(0.3), atol=0)
    with refuses("R must be a rotation (det +1), got a reflection (det -1)"):
        v.as_rotation(np.diag([1.0, 1.0, -1.0]), "R")
    with pytest.raises(InputError, match=r"^R must be an orthonormal 3x3 matrix, got \[\[2\.0"):
        v.as_rotation(2 * np.eye(3), "R")
    with refuses("R must be (3, 3), got shape (3,)"):
        v.as_rotation(np.ones(3), "R")


def test_as_rotations_names_the_bad_matrix():
    stack = np.stack([np.eye(3), _rot_z(1.0)])
    assert v.as_rotations(stack, "rotations", m=2).shape == (2, 3, 3)
    assert v.as_rotations([], "rotations").shape == (0, 3, 3)
    assert v.as_rotations(list(stack), "rotations").shape == (2, 3, 3)
    with refuses("rotations must be a float array of shape (3, 3, 3), got shape (2, 3, 3)"):
        v.as_rotations(stack, "rotations", m=3)
    with refuses("rotations must be a float array of shape (M, 3, 3), got shape (3, 3)"):
        v.as_rotations(np.eye(3), "rotations")
    bad = stack.copy()
    bad[1] *= 1.01
    with refuses("rotations must be orthonormal, got rotations[1] off by 0.0201"):
        v.as_rotations(bad, "rotations")
    flipped = stack.copy()
    flipped[1, 2, 2] = -1.0
    with refuses("rotations must have det +1, got a reflection (det -1) at rotations[1]"):
        v.as_rotations(flipped, "rotations")
    with refuses("rotations must be finite, got NaN or inf"):
        v.as_rotations(np.full((1, 3, 3), np.nan), "rotations")


# ----------------------------------------------------------------------------- the old import path


def test_the_old_names_in_errors_are_the_validation_helpers():
    from lightproto.errors import C_INT_MAX, as_K, as_points, check_range, check_width_height

    assert (as_K, as_points, check_range) == (v.as_K, v.as_points, v.check_range)
    assert check_width_height is v.as_width_height and C_INT_MAX == 2**31 - 1
    assert "check_range" in dir(errors)
    with pytest.raises(AttributeError, match="has no attribute 'check_nothing'"):
        errors.check_nothing  # noqa: B018


def test_every_helper_is_documented_and_listed():
    public = [n for n, f in vars(v).items() if callable(f) and n.startswith(("as_", "check_"))]
    assert sorted(public) == sorted(n for n in v.__all__ if n != "C_INT_MAX")
    for name in public:
        doc = getattr(v, name).__doc__ or ""
        assert "Raises:" in doc and "InputError" in doc, name


# ----------------------------------------------------------------------------- no copies come back


def _module_level_functions(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return [(n.name, n.lineno) for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def copies_of_validation_helpers(package_dir: Path, helpers: set[str]) -> list[str]:
    """``"path:line name"`` for each module-level function outside validation.py named like a helper.

    A private copy (``_as_boxes`` of ``as_boxes``) counts too.
    """
    out = []
    for path in sorted(package_dir.rglob("*.py")):
        if path.name == "validation.py" and path.parent == package_dir:
            continue
        for name, line in _module_level_functions(path):
            if name.lstrip("_") in helpers:
                out.append(f"{path.relative_to(package_dir)}:{line} {name}")
    return out


def test_no_module_defines_its_own_copy_of_a_validation_helper():
    helpers = {n for n in v.__all__ if n.startswith(("as_", "check_"))}
    assert copies_of_validation_helpers(PACKAGE_DIR, helpers) == []


def test_the_copy_scan_finds_a_planted_copy(tmp_path):
    (tmp_path / "validation.py").write_text("def check_bool(name, value):\n    pass\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mod.py").write_text(
        "def _check_bool(name, value):\n    pass\n\n\nclass A:\n    def as_path(self):\n        pass\n"
    )
    assert copies_of_validation_helpers(tmp_path, {"check_bool", "as_path"}) == ["sub/mod.py:1 _check_bool"]
