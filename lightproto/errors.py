"""The error classes lightproto raises on purpose, and :func:`describe` for their messages.

Every public function checks its arguments with the helpers of
:mod:`lightproto.validation`, and a failed check raises :class:`InputError` with a
message of the form ``<argument> must be <expected>, got <actual>``. Geometry that
cannot be solved is not an error: solvers return ``None`` or ``[]``.

The validation helpers used to live here; their old names (``check_range``,
``as_points``, ...) still import from this module and resolve to
:mod:`lightproto.validation`.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

__all__ = [
    "LightprotoError",
    "InputError",
    "ModelError",
    "DataError",
    "describe",
]

#: Old name here -> its name in :mod:`lightproto.validation`. ``check_width_height``
#: returned its pair, so under the naming rule there (``check_*`` returns None,
#: ``as_*`` returns the converted value) it is ``as_width_height``.
_MOVED_TO_VALIDATION = {
    "C_INT_MAX": "C_INT_MAX",
    "as_points": "as_points",
    "as_image": "as_image",
    "as_K": "as_K",
    "as_rotation": "as_rotation",
    "check_range": "check_range",
    "check_width_height": "as_width_height",
}


class LightprotoError(Exception):
    """Base class of every error lightproto raises on purpose."""


class InputError(LightprotoError, ValueError):
    """An argument given to a public function is not what it must be."""


class ModelError(LightprotoError):
    """A model file is missing, corrupt, of another kind or from a newer version."""


class DataError(LightprotoError):
    """A dataset file is missing, malformed or refused (e.g. an unsafe pickle)."""


def describe(x: Any) -> str:
    """Describe a value for an error message: dtype and shape for arrays, else the type.

    Example:
        >>> describe(np.zeros((480, 640), np.float32))
        'float32 array of shape (480, 640)'
    """
    if isinstance(x, np.ndarray):
        return f"{x.dtype} array of shape {x.shape}"
    if isinstance(x, (list, tuple)):
        return f"{type(x).__name__} of length {len(x)}"
    return type(x).__name__


def __getattr__(name: str) -> Any:
    """The old import path of the helpers now in :mod:`lightproto.validation` (PEP 562).

    Resolved on access, not imported at the top: :mod:`lightproto.validation` imports
    the exception classes from this module, so a top-level import here would make the
    two modules import each other. Nothing inside lightproto uses these names; they
    keep user code and older branches working.
    """
    target = _MOVED_TO_VALIDATION.get(name)
    if target is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module("lightproto.validation"), target)


def __dir__() -> list[str]:
    return sorted([*globals(), *_MOVED_TO_VALIDATION])
