from __future__ import annotations

import collections
import os
import pickle
import pickletools
import subprocess

import numpy as np
import pytest

from lightproto.data.safe_pickle import ALLOWED_GLOBALS, dumps_compat, safe_load_pickle, safe_loads
from lightproto.errors import DataError

VALUES = [
    np.arange(6.0).reshape(2, 3),
    np.asfortranarray(np.ones((2, 3), np.float32)),
    np.array([[1, 2]], np.int32)[:, ::-1],
    np.zeros((0, 4, 4)),
    np.array(["bottle", "mug"]),
    np.array([b"ab", b"c"]),
    np.array([1, "x", None], dtype=object),
    np.array([True, False]),
    np.zeros(3, dtype=[("a", "<f4"), ("b", "<i2")]),
    np.float64(1.5),
    np.int32(-3),
    np.bool_(True),
    {"k": [1, 2.5, "s", None, True], 3: (1, 2)},
    {1, 2},
    frozenset({"a"}),
    b"\x00\xffbytes",
    bytearray(b"ba"),
    1 + 2j,
    collections.OrderedDict(a=1),
    slice(1, 5, 2),
    range(3),
]


def _same(a, b) -> bool:
    return type(a) is type(b) and repr(a) == repr(b) and pickle.dumps(a, 4) == pickle.dumps(b, 4)


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
@pytest.mark.parametrize("value", VALUES, ids=lambda v: type(v).__name__)
def test_safe_loads_admits_plain_data_every_protocol(protocol, value):
    assert _same(safe_loads(pickle.dumps(value, protocol=protocol), "mem"), value)


@pytest.mark.parametrize("value", VALUES, ids=lambda v: type(v).__name__)
def test_dumps_compat_round_trip_and_numpy1_names(value):
    data = dumps_compat(value)
    assert _same(safe_loads(data, "mem"), value)
    assert _same(pickle.loads(data), value)  # the plain unpickler of numpy 2 reads numpy 1 names
    names = {arg for op, arg, _ in pickletools.genops(data) if op.name in ("GLOBAL", "STACK_GLOBAL")}
    assert not any("numpy._core" in str(n) for n in names)


def test_dumps_compat_known_opcodes():
    ops = [(op.name, arg) for op, arg, _ in pickletools.genops(dumps_compat(np.arange(2)))]
    assert ops[0] == ("PROTO", 3)
    assert ("GLOBAL", "numpy.core.multiarray _reconstruct") in ops
    assert ("GLOBAL", "numpy ndarray") in ops


def test_python2_style_pickle_is_admitted():
    # what a Python 2 pickle of a numpy array holds: __builtin__ names, a str (latin-1) data buffer
    arr = np.array([1.0, 2.0])
    p2 = (
        b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85U\x01b\x87R(K\x01K\x02"
        b"\x85cnumpy\ndtype\nU\x02f8K\x00K\x01\x87R(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\x89U\x10"
        + arr.tobytes()
        + b"tb."
    )
    np.testing.assert_array_equal(safe_loads(p2, "py2.pkl"), arr)
    assert safe_loads(b"\x80\x02c__builtin__\nset\n]\x85R.", "py2.pkl") == set()


class _Reduce:
    def __init__(self, func, args) -> None:
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


@pytest.mark.parametrize(
    "func, args, refused",
    [
        (os.system, ("touch {marker}",), "system"),
        (subprocess.call, (["touch", "{marker}"],), r"(subprocess|commands)\.call"),  # py2 name at protocol < 3
        (eval, ("open({marker!r}, 'w')",), r"'(builtins|__builtin__)\.eval'"),
        (exec, ("open({marker!r}, 'w')",), r"'(builtins|__builtin__)\.exec'"),
        (getattr, ("text", "upper"), r"'(builtins|__builtin__)\.getattr'"),
        (np.save, ("{marker}", np.zeros(1)), "numpy.save"),
    ],
)
@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_malicious_pickle_is_refused_and_not_run(tmp_path, func, args, refused, protocol):
    marker = tmp_path / "pwned"
    args = tuple(a.format(marker=str(marker)) if isinstance(a, str) else a for a in args)
    args = tuple([x.format(marker=str(marker)) for x in a] if isinstance(a, list) else a for a in args)
    path = tmp_path / "evil_label.pkl"
    path.write_bytes(pickle.dumps({"class_ids": [1], "x": _Reduce(func, args)}, protocol=protocol))
    with pytest.raises(DataError, match=refused) as e:
        safe_load_pickle(path)
    assert str(path) in str(e.value) and "refused" in str(e.value)
    assert not marker.exists() and not (tmp_path / "pwned.npy").exists()


def test_refused_message_names_module_and_name():
    with pytest.raises(DataError, match=r"^src: refused to load pickle global 'posix.system' "):
        safe_loads(b"cposix\nsystem\n(S'true'\ntR.", "src")


def test_codecs_encode_only_latin1():
    ok = pickle.dumps(b"\xff\x00", protocol=2)  # protocol 2 writes bytes as _codecs.encode(str, 'latin1')
    assert b"_codecs" in ok and safe_loads(ok, "m") == b"\xff\x00"
    bad = b"\x80\x02c_codecs\nencode\nX\x03\x00\x00\x00abcX\x06\x00\x00\x00rot_13\x86R."
    with pytest.raises(DataError, match="latin1"):
        safe_loads(bad, "m")


def test_no_other_globals_are_allowed():
    modules = {m for m, _ in ALLOWED_GLOBALS}
    assert modules == {
        "numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric", "numpy._core.numeric",
        "builtins", "collections", "_codecs",
    }  # fmt: skip
    assert not {"eval", "exec", "getattr", "open", "__import__", "compile"} & {n for _, n in ALLOWED_GLOBALS}


def test_object_array_contents_go_through_the_same_filter(tmp_path):
    arr = np.array([_Reduce(os.system, ("true",))], dtype=object)
    with pytest.raises(DataError, match="system"):
        safe_loads(pickle.dumps(arr), "obj")


def test_persistent_id_is_refused():
    class P(pickle.Pickler):
        def persistent_id(self, obj):
            return "ext" if obj == "x" else None

    import io

    buf = io.BytesIO()
    P(buf).dump(["x"])
    with pytest.raises(DataError, match="persistent"):
        safe_loads(buf.getvalue(), "m")


@pytest.mark.parametrize(
    "data", [b"", b"\x80\x04", pickle.dumps({"a": np.arange(100)})[:50], b"not a pickle", b"\x80\x02K\x01K\x02s."]
)
def test_malformed_pickle_raises_data_error(data):
    with pytest.raises(DataError, match="^bad.pkl: malformed pickle"):
        safe_loads(data, "bad.pkl")


def test_safe_load_pickle_missing_file(tmp_path):
    with pytest.raises(DataError, match="nope.pkl: file not found"):
        safe_load_pickle(tmp_path / "nope.pkl")
    with pytest.raises(DataError, match="cannot read"):
        safe_load_pickle(tmp_path)


def test_safe_loads_rejects_non_bytes():
    with pytest.raises(DataError, match="must be bytes"):
        safe_loads("text", "m")  # type: ignore[arg-type]
