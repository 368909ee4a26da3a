"""Image corruptions of the robustness evaluation (the paper's Table 4) through ``imagecorruptions``.

The paper measures the drop in accuracy under eight of the common corruptions of Hendrycks and
Dietterich as packaged by Michaelis et al. (``imagecorruptions``): :data:`CORRUPTIONS`, applied at
one severity in 1..5. This module wraps that package: it checks the arguments, seeds the package's
random draws without leaking into the caller's RNG, and says how to install it when it is missing.

The package is an optional dependency (the ``robustness`` extra) and is imported only inside the
functions here, so this module imports without it. Only the maintained fork works today:

- ``imagecorruptions`` 1.1.2 (2020, the original) fails at import with setuptools >= 81 (it imports
  ``pkg_resources``), and then in ``gaussian_blur`` (scikit-image removed ``multichannel=``) and in
  ``fog`` (numpy 2 removed ``np.float_``).
- ``imagecorruptions-imaug`` 1.1.5 (the fork; same module name ``imagecorruptions``) works with
  numpy 2.4, scipy 1.17 and scikit-image 0.26. With a seeded global RNG its outputs equal those of
  the original (made importable) bit for bit for six of the eight; ``fog`` differs by at most one
  grey level in ~1e-5 of the pixels (a float32 fractal), and ``frost`` draws from six frost images
  instead of five (the original never picked ``frost6.jpg``). The frost images ship in the wheel.

Both declare ``opencv-python`` as a dependency. That wheel writes the same ``cv2`` module files as
lightproto's ``opencv-contrib-python-headless`` and, installed after it, replaces the contrib build:
``cv2.xfeatures2d`` is then only an empty namespace left by the contrib type stubs, and
``cv2.xfeatures2d.DAISY_create`` is gone. Hence the recipe of :data:`INSTALL_RECIPE`: the extra lists
the package's real dependencies except ``opencv-python``, and the package itself is installed with
``--no-deps``. ``pip check`` then reports ``imagecorruptions-imaug 1.1.5 requires opencv-python,
which is not installed``; that line is expected. :func:`check_opencv_contrib` detects a replaced
build and says how to repair it.

Usage::

    from lightproto.data.corrupt import CORRUPTIONS, corrupt, require_imagecorruptions

    require_imagecorruptions()                    # once, for a clear error before a long run
    for name in CORRUPTIONS:
        out = corrupt(image, name, severity=3, seed=index)   # (H, W, 3) uint8 RGB, same size

References:
    Hendrycks, Dietterich. Benchmarking Neural Network Robustness to Common Corruptions and
    Perturbations. ICLR 2019, arXiv:1903.12261. Michaelis et al. Benchmarking Robustness in Object
    Detection: Autonomous Driving when Winter is Coming. arXiv:1907.07484.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, LightprotoError, describe
from ..validation import as_image, check_range

__all__ = [
    "CORRUPTIONS",
    "SEVERITIES",
    "MIN_IMAGE_SIZE",
    "IMAGECORRUPTIONS_DISTRIBUTION",
    "IMAGECORRUPTIONS_VERSION",
    "ROBUSTNESS_REQUIREMENTS",
    "INSTALL_RECIPE",
    "OPENCV_DISTRIBUTIONS",
    "DependencyError",
    "corrupt",
    "corruption_names",
    "require_imagecorruptions",
    "check_opencv_contrib",
]

#: The paper's eight corruptions (Table 4), in the imagecorruptions spelling.
CORRUPTIONS: tuple[str, ...] = (
    "speckle_noise",
    "gaussian_noise",
    "gaussian_blur",
    "defocus_blur",
    "jpeg_compression",
    "elastic_transform",
    "frost",
    "fog",
)

#: Severity levels accepted by imagecorruptions.
SEVERITIES: tuple[int, ...] = (1, 2, 3, 4, 5)

#: imagecorruptions refuses images narrower or lower than this (pixels).
MIN_IMAGE_SIZE = 32

#: The distribution that provides the ``imagecorruptions`` module and works with numpy 2.
IMAGECORRUPTIONS_DISTRIBUTION = "imagecorruptions-imaug"
#: The version the recipe was verified with (numpy 2.4.6, scipy 1.17.1, scikit-image 0.26.0, numba 0.68.1).
IMAGECORRUPTIONS_VERSION = "1.1.5"

#: The ``robustness`` extra: imagecorruptions-imaug's dependencies less opencv-python (numpy and
#: scipy are core dependencies). scikit-image stays below 1.0 because the fork picks
#: ``channel_axis=`` over ``multichannel=`` by testing the minor version alone (>= 19).
ROBUSTNESS_REQUIREMENTS: tuple[str, ...] = ("scikit-image>=0.19,<1", "numba>=0.53", "Pillow>=5.4.1")

#: How to install the optional corruption package without replacing the OpenCV contrib build.
INSTALL_RECIPE = (
    'pip install "lightproto[robustness]"   (from a checkout: pip install -e ".[robustness]"; or directly: '
    + "pip install "
    + " ".join(f'"{r}"' for r in ROBUSTNESS_REQUIREMENTS)
    + f")\n  then: pip install --no-deps {IMAGECORRUPTIONS_DISTRIBUTION}=={IMAGECORRUPTIONS_VERSION}\n"
    "--no-deps matters: the package requires opencv-python, whose cv2 files would replace the "
    "opencv-contrib-python-headless build lightproto needs"
)

#: The PyPI wheels that all install the one ``cv2`` module.
OPENCV_DISTRIBUTIONS: tuple[str, ...] = (
    "opencv-contrib-python-headless",
    "opencv-contrib-python",
    "opencv-python-headless",
    "opencv-python",
)

_CONTRIB = "opencv-contrib-python-headless"
_SEED_MAX = 2**32 - 1  # np.random.seed accepts [0, 2**32 - 1]


class DependencyError(LightprotoError, ImportError):
    """An optional dependency is missing or unusable, or the OpenCV build is the wrong one.

    It is a :class:`~lightproto.errors.LightprotoError` (the CLI prints ``error: ...`` and exits 2)
    and an :class:`ImportError` (callers that treat a missing optional package as such keep working).
    """


def _dist_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def require_imagecorruptions(module: str = "imagecorruptions") -> ModuleType:
    """Import the corruption package, or raise an error that gives the install recipe.

    Also checks that the OpenCV contrib build survived its installation (:func:`check_opencv_contrib`).

    Args:
        module: the module to import; the default is the package's. Any other name is for tests
            (a module that does not exist shows the message a user without the package gets).

    Returns:
        The imported module (``corrupt`` and the corruption functions are its attributes).

    Raises:
        DependencyError: if the module cannot be imported, if the 2020 ``imagecorruptions``
            distribution is installed (it does not work with numpy 2 and it shares the module name
            with the fork), or if ``cv2`` is not the contrib build. The message holds
            :data:`INSTALL_RECIPE`.
        InputError: if ``module`` is not a non-empty string.

    Example:
        >>> require_imagecorruptions("lightproto_no_such_module")
        Traceback (most recent call last):
        ...
        lightproto.data.corrupt.DependencyError: the robustness evaluation needs ...
    """
    if not isinstance(module, str) or not module:
        raise InputError(f"module must be a non-empty module name, got {describe(module)}")
    original = _dist_version("imagecorruptions") if module == "imagecorruptions" else None
    if original is not None:
        others = [n for n in OPENCV_DISTRIBUTIONS if n != _CONTRIB and _dist_version(n) is not None]
        opencv = f"\nOpenCV: {', '.join(others)} came along; {_opencv_repair()}" if others else ""
        raise DependencyError(
            f"the robustness evaluation needs {IMAGECORRUPTIONS_DISTRIBUTION}, but the original "
            f"imagecorruptions {original} is installed, which does not work with numpy 2 / current "
            "scikit-image and shares its module files with the fork; run "
            f"`pip uninstall -y imagecorruptions {IMAGECORRUPTIONS_DISTRIBUTION}`, then install with:\n  "
            f"{INSTALL_RECIPE}{opencv}"
        )
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise DependencyError(
            f"the robustness evaluation needs the {module!r} package ({IMAGECORRUPTIONS_DISTRIBUTION}), "
            f"which cannot be imported ({type(exc).__name__}: {exc}); install it with:\n  {INSTALL_RECIPE}"
        ) from exc
    check_opencv_contrib()
    return mod


def check_opencv_contrib(cv2_module: ModuleType | None = None) -> None:
    """Raise if ``cv2`` is not the OpenCV contrib build that lightproto needs.

    The test is ``cv2.xfeatures2d.DAISY_create`` (used by the frozen feature backends), not
    ``hasattr(cv2, "xfeatures2d")``: when another OpenCV wheel (``opencv-python``, pulled in by
    ``imagecorruptions``) overwrites the contrib files, ``cv2.xfeatures2d`` still exists as an empty
    namespace package made of the contrib type stubs.

    Args:
        cv2_module: the module to check; default ``import cv2``.

    Raises:
        DependencyError: if cv2 cannot be imported or lacks the contrib modules; the message lists
            the installed OpenCV wheels and the repair command
            ``pip install --force-reinstall --no-deps opencv-contrib-python-headless==<version>``.

    Example:
        >>> check_opencv_contrib()          # the contrib build: nothing happens
        >>> check_opencv_contrib(ModuleType("cv2"))
        Traceback (most recent call last):
        ...
        lightproto.data.corrupt.DependencyError: cv2 ... is not the OpenCV contrib build ...
    """
    if cv2_module is None:
        try:
            import cv2 as cv2_module
        except ImportError as exc:
            raise DependencyError(f"cv2 cannot be imported ({exc}); {_opencv_repair()}") from exc
    xfeatures2d = getattr(cv2_module, "xfeatures2d", None)
    if xfeatures2d is not None and callable(getattr(xfeatures2d, "DAISY_create", None)):
        return
    version = getattr(cv2_module, "__version__", None)
    where = getattr(cv2_module, "__file__", None)
    what = f"OpenCV {version}" if version else "no __version__: the module files are incomplete"
    found = "cv2.xfeatures2d exists but has no DAISY_create" if xfeatures2d is not None else "no cv2.xfeatures2d"
    raise DependencyError(
        f"cv2 ({what}; {where}) is not the OpenCV contrib build lightproto needs ({found}); {_opencv_repair()}"
    )


def _opencv_repair() -> str:
    installed = [(n, v) for n in OPENCV_DISTRIBUTIONS if (v := _dist_version(n)) is not None]
    listed = ", ".join(f"{n} {v}" for n, v in installed) or "none"
    pin = dict(installed).get(_CONTRIB)
    others = [n for n, _ in installed if n != _CONTRIB]
    repair = f"pip install --force-reinstall --no-deps {_CONTRIB}" + (f"=={pin}" if pin else "")
    text = (
        f"installed OpenCV wheels: {listed} (they all write the one cv2 module, the last installed wins); "
        f"repair with: {repair}"
    )
    if others:
        text += (
            f"; to drop {', '.join(others)}, uninstall {'them' if len(others) > 1 else 'it'} BEFORE that command "
            "(`pip uninstall` deletes the shared cv2 files)"
        )
    return text


def corruption_names(spec: str) -> tuple[str, ...]:
    """Resolve a command-line corruption spec: one name, a comma-separated list, or ``"all"``.

    Args:
        spec: ``"all"`` (the eight of :data:`CORRUPTIONS`, in that order), or names from it.

    Returns:
        The names, in the order given, without repeats.

    Raises:
        InputError: on an unknown or empty name.

    Example:
        >>> corruption_names("fog,frost")
        ('fog', 'frost')
        >>> len(corruption_names("all"))
        8
    """
    if not isinstance(spec, str):
        raise InputError(f"corruption must be a name, a comma-separated list or 'all', got {describe(spec)}")
    if spec.strip() == "all":
        return CORRUPTIONS
    names = [s.strip() for s in spec.split(",")]
    for name in names:
        _check_name(name)
    return tuple(dict.fromkeys(names))


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or name not in CORRUPTIONS:
        given = repr(name) if isinstance(name, str) else describe(name)
        raise InputError(f"name must be one of {', '.join(CORRUPTIONS)} (the paper's eight), got {given}")
    return name


def corrupt(image: NDArray[np.uint8], name: str, severity: int = 3, seed: int | None = 0) -> NDArray[np.uint8]:
    """Apply one of the paper's corruptions to an RGB image.

    Args:
        image: (H, W, 3) uint8 RGB, H and W at least :data:`MIN_IMAGE_SIZE`. Not modified.
        name: one of :data:`CORRUPTIONS`.
        severity: integer in 1..5 (the paper uses 3).
        seed: integer in [0, 2**32 - 1] that fixes the random draws (noise, displacement field,
            frost image and crop, fog fractal); None draws a fresh one. Blurs and JPEG use none.

    Returns:
        (H, W, 3) uint8 RGB, a new array of the input's size.

    Raises:
        InputError: on a bad image, name, severity or seed.
        DependencyError: if the package is missing or unusable (see :func:`require_imagecorruptions`).

    Note:
        imagecorruptions draws from numpy's global RNG (``np.random.normal`` etc.). This function
        saves that RNG's state, seeds it with ``seed``, runs the corruption and restores the saved
        state even on error, so the caller's global stream is as if nothing had been drawn. The
        global RNG is shared by all threads: do not call this while another thread draws from
        ``np.random.*`` (either would perturb the other). For a dataset pass a distinct seed per image
        (e.g. its index), else every image gets the same noise pattern and frost crop. The package
        truncates its float result to uint8 (``np.uint8``), it does not round.

    Example:
        >>> img = np.full((32, 48, 3), 128, np.uint8)
        >>> corrupt(img, "snow")            # arguments are checked before the package is imported
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: name must be one of speckle_noise, ..., fog (the paper's eight), got 'snow'
    """
    image = as_image(image, min_size=MIN_IMAGE_SIZE)
    _check_name(name)
    check_range("severity", severity, SEVERITIES[0], SEVERITIES[-1], integer=True)
    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    check_range("seed", seed, 0, _SEED_MAX, integer=True)
    ic = require_imagecorruptions()
    state = np.random.get_state()
    try:
        np.random.seed(int(seed))
        out = ic.corrupt(np.ascontiguousarray(image), severity=int(severity), corruption_name=name)
    finally:
        np.random.set_state(state)
    out = np.asarray(out)
    if out.shape != image.shape or out.dtype != np.uint8:
        raise DependencyError(
            f"imagecorruptions {name!r} returned {describe(out)} for a {describe(image)}; "
            f"expected the input's shape and uint8 (is {IMAGECORRUPTIONS_DISTRIBUTION} "
            f"{IMAGECORRUPTIONS_VERSION} installed?)"
        )
    return np.ascontiguousarray(out)
