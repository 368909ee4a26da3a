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

The admitted globals can still be asked to build huge objects from a few bytes
(``bytearray(2**31)``, ``list(range(10**8))``, an ``ndarray`` with zero strides, a memo
index of 2**31, a list nested a million deep). So the data is bounded as well, and a
pickle over any of these limits is refused with a ``DataError`` before the object is
built (or, for what only the finished object shows, before it is returned):

- :data:`MAX_PICKLE_BYTES`: the size of the pickle;
- :data:`MAX_ARRAY_BYTES` / :data:`MAX_ARRAY_ELEMENTS`: one array's logical size (elements
  times item size, whatever its strides) and element count; also the size a
  ``bytes``/``bytearray`` constructor may be asked for;
- :data:`MAX_TOTAL_ARRAY_BYTES`: all arrays of the pickle together, each occurrence counted;
- :data:`MAX_ITEMS`: the objects of the result counted as a tree (shared references count
  each time they appear, as a consumer that walks the result would see them), and the
  length a container constructor may be asked for;
- :data:`MAX_DEPTH`: the nesting depth of containers (a self-containing one is refused).

Before unpickling, the opcode stream is checked (:func:`pickletools.genops`): memo
indices must be those a pickler writes (0, 1, 2, ... in order), and the extension
registry opcodes (``EXT1/2/4``) are refused.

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

__all__ = [
    "safe_load_pickle", "safe_loads", "dumps_compat", "ALLOWED_GLOBALS", "MAX_PICKLE_BYTES", "MAX_ARRAY_BYTES",
    "MAX_ARRAY_ELEMENTS", "MAX_TOTAL_ARRAY_BYTES", "MAX_ITEMS", "MAX_DEPTH",
]  # fmt: skip

#: Largest pickle accepted, in bytes (a NOCS label is a few KB, a results list a few MB).
MAX_PICKLE_BYTES = 512 * 2**20
#: Largest logical size of one array (elements x item size), and of a bytes/bytearray built by a call.
MAX_ARRAY_BYTES = 512 * 2**20
#: Most elements of one array.
MAX_ARRAY_ELEMENTS = 2**27
#: Largest logical size of all arrays of one pickle together.
MAX_TOTAL_ARRAY_BYTES = 2 * 2**30
#: Most objects in the result, counted as a tree; also the longest container a call may build.
MAX_ITEMS = 5_000_000
#: Deepest nesting of containers (lists, tuples, dicts, sets, object arrays).
MAX_DEPTH = 32


class _Refused(pickle.UnpicklingError):
    """A bound of the module docstring was exceeded (reported as 'refused', not 'malformed')."""


def _latin1_encode(text: str, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes; only latin-1 is accepted."""
    try:
        name = codecs.lookup(encoding).name if isinstance(encoding, str) else None
    except LookupError:
        name = None
    if not isinstance(text, str) or name != "iso8859-1":
        raise pickle.UnpicklingError(f"_codecs.encode is admitted only as (str, 'latin1'), got encoding {encoding!r}")
    return text.encode("latin-1")


def _check_pickle_limit(what: str, n: int, limit: int) -> None:
    """Refuse ``n`` above ``limit``; ``what`` reads as 'a list of length', 'an array of bytes'."""
    if n > limit:
        raise _Refused(f"{what} {n} exceeds the limit of {limit}")


class _NdarrayClass:
    """Stands for ``numpy.ndarray`` in a pickle: usable only as ``_reconstruct``'s class.

    Calling ``numpy.ndarray(shape, dtype, buffer, offset, strides)`` from a pickle would
    build views with any strides (a 1-byte buffer seen as 10**9 elements); numpy's own
    pickles never call it.
    """

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise _Refused("numpy.ndarray may only be rebuilt through numpy's _reconstruct, not called")


_NDARRAY = _NdarrayClass()


def _array_elements(shape: Any) -> int:
    dims = (shape,) if isinstance(shape, int) else tuple(shape)
    n = 1
    for d in dims:
        n *= max(int(d), 0)
    return n


def _numpy_helpers() -> dict[tuple[str, str], Any]:
    mu = np._core.multiarray  # type: ignore[attr-defined]
    nu = np._core.numeric  # type: ignore[attr-defined]

    def reconstruct(cls: Any, shape: Any, dtype: Any) -> Any:
        if cls is not _NDARRAY:
            raise _Refused(f"_reconstruct is admitted only for numpy.ndarray, got {type(cls).__name__}")
        _check_pickle_limit("an array of elements", _array_elements(shape), MAX_ARRAY_ELEMENTS)
        return mu._reconstruct(np.ndarray, shape, dtype)

    def frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> Any:
        _check_pickle_limit("an array of elements", _array_elements(shape), MAX_ARRAY_ELEMENTS)
        return nu._frombuffer(buf, dtype, shape, order)

    table: dict[tuple[str, str], Any] = {("numpy", "ndarray"): _NDARRAY, ("numpy", "dtype"): np.dtype}
    for pkg in ("numpy.core", "numpy._core"):
        table[(f"{pkg}.multiarray", "_reconstruct")] = reconstruct
        table[(f"{pkg}.multiarray", "scalar")] = mu.scalar
        table[(f"{pkg}.numeric", "_frombuffer")] = frombuffer
    return table


def _bounded_container(kind: type) -> Any:
    """``kind(iterable)`` with the iterable's length checked against MAX_ITEMS first."""

    def build(*args: Any, **kwargs: Any) -> Any:
        for a in (*args, *kwargs.values()):
            try:
                n = len(a)
            except TypeError:
                continue
            except OverflowError:  # len(range(10**30))
                n = MAX_ITEMS + 1
            _check_pickle_limit(f"a {kind.__name__} of length", n, MAX_ITEMS)
        return kind(*args, **kwargs)

    build.__name__ = build.__qualname__ = kind.__name__
    return build


def _bounded_bytes(kind: type) -> Any:
    """``bytes(n)`` / ``bytearray(n)`` with an integer size checked against MAX_ARRAY_BYTES."""

    def build(*args: Any) -> Any:
        if args and isinstance(args[0], int):
            _check_pickle_limit(f"a {kind.__name__} of size", args[0], MAX_ARRAY_BYTES)
        elif args and not isinstance(args[0], (str, bytes, bytearray)):
            _check_pickle_limit(f"a {kind.__name__} of length", len(args[0]), MAX_ARRAY_BYTES)
        return kind(*args)

    build.__name__ = build.__qualname__ = kind.__name__
    return build


def _builtin_types() -> dict[tuple[str, str], Any]:
    kinds = (int, float, complex, str, bool, slice, range)
    table: dict[tuple[str, str], Any] = {("builtins", t.__name__): t for t in kinds}
    for t in (list, tuple, dict, set, frozenset):
        table[("builtins", t.__name__)] = _bounded_container(t)
    for t in (bytes, bytearray):
        table[("builtins", t.__name__)] = _bounded_bytes(t)
    table[("collections", "OrderedDict")] = _bounded_container(collections.OrderedDict)
    table[("_codecs", "encode")] = _latin1_encode
    return table


def _check_opcodes(data: bytes) -> None:
    """Refuse memo indices a pickler never writes and the extension-registry opcodes."""
    puts = 0
    for op, arg, _ in pickletools.genops(data):
        if op.name in ("PUT", "BINPUT", "LONG_BINPUT"):
            if int(arg) > puts:
                raise _Refused(f"memo index {arg} out of sequence (expected at most {puts})")
            puts = max(puts, int(arg) + 1)
        elif op.name == "MEMOIZE":
            puts += 1
        elif op.name in ("EXT1", "EXT2", "EXT4"):
            raise _Refused(f"opcode {op.name} (the copyreg extension registry)")


_CONTAINERS = (np.ndarray, dict, list, tuple, set, frozenset)


def _children(x: Any) -> list[Any] | None:
    """The elements of a container or object array (None for a plain array); checks array limits."""
    if isinstance(x, np.ndarray):
        _check_pickle_limit("an array of elements", x.size, MAX_ARRAY_ELEMENTS)
        _check_pickle_limit("an array of bytes", x.size * max(x.itemsize, 1), MAX_ARRAY_BYTES)
        if not x.dtype.hasobject:
            return None
        _check_pickle_limit("an object array of elements", x.size, MAX_ITEMS)
        return x.reshape(-1).tolist()
    if isinstance(x, dict):
        return [*x.keys(), *x.values()]
    return list(x)


def _check_result(obj: Any) -> None:
    """Enforce MAX_ITEMS, MAX_DEPTH and the array limits on the result, counted as a tree.

    Shared references count every time they appear (a consumer walking the result sees them
    so), yet each distinct object is visited once: the tree size, height and array bytes of
    a subtree are computed bottom-up and reused, so a 1 KB pickle of lists referencing lists
    (10**12 leaves as a tree) is refused at once. A container that contains itself is refused.
    """
    if not isinstance(obj, _CONTAINERS):
        return
    done: dict[int, tuple[int, int, int]] = {}  # id -> (objects, height, array bytes) of the subtree
    open_ids: set[int] = set()
    stack: list[tuple[Any, int, list[Any] | None]] = [(obj, 0, None)]
    while stack:
        x, depth, kids = stack.pop()
        if kids is None:  # first visit: descend
            if id(x) in done:  # shared: its subtree is known, but here it may sit deeper
                if depth + done[id(x)][1] > MAX_DEPTH:
                    raise _Refused(f"containers nested deeper than {MAX_DEPTH}")
                continue
            if id(x) in open_ids:
                raise _Refused("a container contains itself")
            if depth + 1 > MAX_DEPTH:
                raise _Refused(f"containers nested deeper than {MAX_DEPTH}")
            elements = _children(x)
            if elements is None:  # a plain array
                done[id(x)] = (1, 1, x.size * max(x.itemsize, 1))
                continue
            open_ids.add(id(x))
            nested = [c for c in elements if isinstance(c, _CONTAINERS)]
            stack.append((x, depth, [len(elements) - len(nested), *nested]))
            stack.extend((c, depth + 1, None) for c in nested)
            continue
        scalars, *nested = kids  # second visit: every nested subtree is done
        items, height, nbytes = 1 + scalars, 1, 0
        if isinstance(x, np.ndarray):
            nbytes = x.size * max(x.itemsize, 1)
        for c in nested:
            c_items, c_height, c_bytes = done[id(c)]
            items, height, nbytes = items + c_items, max(height, 1 + c_height), nbytes + c_bytes
        if items > MAX_ITEMS:
            raise _Refused(f"the result holds more than {MAX_ITEMS} objects (counted as a tree)")
        _check_pickle_limit("arrays of total bytes", nbytes, MAX_TOTAL_ARRAY_BYTES)
        open_ids.discard(id(x))
        done[id(x)] = (items, height, nbytes)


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
    if len(data) > MAX_PICKLE_BYTES:
        raise DataError(f"{source}: refused pickle of {len(data)} bytes (the limit is {MAX_PICKLE_BYTES})")
    data = bytes(data)
    try:
        _check_opcodes(data)
        obj = _RestrictedUnpickler(io.BytesIO(data), source).load()
        _check_result(obj)
        return obj
    except DataError:
        raise
    except _Refused as e:
        raise DataError(f"{source}: refused pickle: {e}") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            MemoryError, OverflowError, UnicodeDecodeError, RecursionError, LookupError) as e:  # fmt: skip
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
        size = p.stat().st_size
        if size > MAX_PICKLE_BYTES:
            raise DataError(f"{p}: refused pickle of {size} bytes (the limit is {MAX_PICKLE_BYTES})")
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
