from __future__ import annotations

import os
import stat

import pytest

from lightproto._io import atomic_path, atomic_write_bytes, atomic_write_text


def test_atomic_write_replaces_and_is_world_readable(tmp_path):
    p = tmp_path / "sub" / "f.txt"
    atomic_write_text(p, "one")
    atomic_write_text(p, "two")
    assert p.read_text() == "two"
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o644
    assert [x.name for x in p.parent.iterdir()] == ["f.txt"]


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    p = tmp_path / "f.bin"
    atomic_write_bytes(p, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["f.bin"]
