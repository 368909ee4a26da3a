"""lightproto: category-level object detection and 9D pose from one RGB image.

The public API (shared/DESIGN.md): :func:`detect`, :class:`Detector`,
:class:`Detection`, :class:`Camera`, :data:`CATEGORIES` and the error classes.
Importing lightproto does not import torch; the detector loads it on first use.
"""

from __future__ import annotations

from .camera import Camera
from .errors import DataError, InputError, LightprotoError, ModelError
from .types import CATEGORIES, SYMMETRIC_CATEGORIES, Correspondences, Detection, PoseHypothesis

__version__ = "0.1.0"

__all__ = [
    "detect",
    "Detector",
    "CATEGORIES",
    "SYMMETRIC_CATEGORIES",
    "Camera",
    "Correspondences",
    "Detection",
    "PoseHypothesis",
    "LightprotoError",
    "InputError",
    "ModelError",
    "DataError",
    "__version__",
]


def __getattr__(name: str) -> object:
    # The detector needs torch; import it on first use so that `import lightproto.solvers`
    # (numpy, OpenCV, pycolmap only) never loads torch.
    if name in ("detect", "Detector"):
        from . import detector

        return getattr(detector, name)
    raise AttributeError(f"module 'lightproto' has no attribute {name!r}")
