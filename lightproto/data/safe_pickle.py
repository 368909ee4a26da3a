"""Restricted pickle loading (and field-compatible pickle writing) for dataset files.

Dataset pickles (``_label.pkl``, ``results_*.pkl``) come from anywhere, and a plain
:func:`pickle.load` runs whatever callable a file names. :func:`safe_load_pickle` admits
only what these files legitimately hold:

- numpy arrays (``ndarray``, ``dtype`` and numpy's own reconstruction helpers
  ``_reconstruct``, ``_frombuffer``, under both the numpy 1 ``numpy.core`` and the
  numpy 2 ``numpy._core`` names) and numpy scalars (``scalar``);
- builtin containers and scalars (list, tuple, dict, set, frozenset, ``OrderedDict``,
  int, float, complex, str, bytes, bytearray, bool, slice, range), also under their
  Python 2 names (``__builtin__``, mapped as :mod:`pickle` maps them);
- ``_codecs.encode`` restricted to latin-1, which protocol-2 pickles use for bytes.

Any other global raises :class:`~lightproto.errors.DataError` naming the file and the
refused ``module.name``, before anything is called. Globals are mapped to fixed objects
from a table: no module is imported on behalf of a file.

:func:`dumps_compat` writes pickles the field's tools (Python 3, numpy 1.x or 2.x) can
read: protocol 3 with numpy's globals under their numpy 1 names.
"""

from __future__ import annotations

import _compat_pickle
import codecs
import collections
import io
import os
import pickle
import pickletools
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError

__all__ = ["safe_load_pickle", "safe_loads", "dumps_compat", "ALLOWED_GLOBALS"]


def _latin1_encode(text: str, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes; only latin-1 is accepted."""
    if not isinstance(text, str) or codecs.lookup(encoding).name != "iso8859-1":
        raise pickle.UnpicklingError(f"_codecs.encode is admitted only as (str, 'latin1'), got encoding {encoding!r}")
    return text.encode("latin-1")


def _numpy_helpers() -> dict[tuple[str, str], Any]:
    mu = np._core.multiarray  # type: ignore[attr-defined]
    nu = np._core.numeric  # type: ignore[attr-defined]
    table: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for pkg in ("numpy.core", "numpy._core"):
        table[(f"{pkg}.multiarray", "_reconstruct")] = mu._reconstruct
        table[(f"{pkg}.multiarray", "scalar")] = mu.scalar
        table[(f"{pkg}.numeric", "_frombuffer")] = nu._frombuffer
    return table


def _builtin_types() -> dict[tuple[str, str], Any]:
    kinds = (list, tuple, dict, set, frozenset, int, float, complex, str, bytes, bytearray, bool, slice, range)
    table: dict[tuple[str, str], Any] = {("builtins", t.__name__): t for t in kinds}
    table[("collections", "OrderedDict")] = collections.OrderedDict
    table[("_codecs", "encode")] = _latin1_encode
    return table


#: ``(module, name) -> object`` that a dataset pickle may reference; everything else is refused.
ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {**_numpy_helpers(), **_builtin_types()}


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, source: str) -> None:
        # latin-1 lets numpy arrays pickled by Python 2 load (numpy's documented choice).
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (__builtin__.xrange, ...), renamed as pickle's own find_class does
        key = _compat_pickle.NAME_MAPPING.get((module, name))
        if key is None:
            key = (_compat_pickle.IMPORT_MAPPING.get(module, module), name)
        obj = ALLOWED_GLOBALS.get(key)
        if obj is None:
            raise DataError(
                f"{self._source}: refused to load pickle global '{module}.{name}' "
                "(only numpy arrays, numpy scalars and builtin containers are allowed)"
            )
        return obj

    def persistent_load(self, pid: Any) -> Any:
        raise DataError(f"{self._source}: refused pickle persistent id {pid!r} (not a plain data pickle)")


def safe_loads(data: bytes, source: str) -> object:
    """Unpickle ``data`` admitting only numpy arrays, numpy scalars and builtin containers.

    Args:
        data: the pickle's bytes.
        source: what to call the data in error messages (usually the file path).

    Returns:
        The unpickled object.

    Raises:
        DataError: naming ``source`` and the refused ``module.name`` for any other
            global, or saying what is wrong with a truncated or malformed pickle.

    Example:
        >>> safe_loads(pickle.dumps({"a": [1, 2.5]}), "mem")
        {'a': [1, 2.5]}
        >>> safe_loads(pickle.dumps(print), "evil.pkl")
        Traceback (most recent call last):
        ...
        lightproto.errors.DataError: evil.pkl: refused to load pickle global 'builtins.print' ...
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DataError(f"{source}: pickle data must be bytes, got {type(data).__name__}")
    try:
        return _RestrictedUnpickler(io.BytesIO(bytes(data)), source).load()
    except DataError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            MemoryError, OverflowError, UnicodeDecodeError, RecursionError) as e:  # fmt: skip
        raise DataError(f"{source}: malformed pickle ({type(e).__name__}: {e})") from None


def safe_load_pickle(path: str | os.PathLike[str]) -> object:
    """Load a pickle file through the restricted unpickler of :func:`safe_loads`.

    Args:
        path: the ``.pkl`` file.

    Returns:
        The unpickled object.

    Raises:
        DataError: if the file is missing or unreadable, malformed, or references any
            global other than numpy arrays, numpy scalars and builtin containers; the
            message names the file (and the refused ``module.name``).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{p}: file not found") from None
    except OSError as e:
        raise DataError(f"{p}: cannot read ({e.strerror or e})") from None
    return safe_loads(data, str(p))


def dumps_compat(obj: object) -> bytes:
    """Pickle ``obj`` so that both numpy 1.x and 2.x (and :func:`safe_loads`) read it.

    numpy 2 pickles arrays through ``numpy._core.multiarray``, a module numpy 1.x before
    1.26 does not have; the field's tools (NOCS, object-deformnet) run on numpy 1. This
    writes protocol 3 (bytes without the latin-1 detour, no framing) and renames the
    numpy globals to their numpy 1 spelling, ``numpy.core.*``, which numpy 2 still loads.

    Args:
        obj: plain data: numpy arrays and scalars in builtin containers.

    Returns:
        The pickle's bytes.

    Example:
        >>> b = dumps_compat({"x": np.arange(2)})
        >>> b"numpy._core" in b, b"numpy.core.multiarray" in b
        (False, True)
        >>> safe_loads(b, "mem")["x"]
        array([0, 1])
    """
    data = pickle.dumps(obj, protocol=3)
    out = bytearray()
    ops = list(pickletools.genops(data))
    ends = [pos for _, _, pos in ops[1:]] + [len(data)]
    for (op, arg, pos), end in zip(ops, ends, strict=True):
        if op.name == "GLOBAL" and str(arg).startswith("numpy._core."):
            module, name = str(arg).split(" ", 1)
            out += b"c" + ("numpy.core." + module[len("numpy._core.") :]).encode() + b"\n" + name.encode() + b"\n"
        else:
            out += data[pos:end]
    return bytes(out)
