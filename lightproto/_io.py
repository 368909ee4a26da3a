"""Atomic file writing; moved to :mod:`lightproto.io.atomic`, re-exported here for old imports."""

from __future__ import annotations

from .io.atomic import (
    atomic_path,
    atomic_save,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    is_temporary,
    remove_stale_temporaries,
    write_text_output,
)

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_path",
    "atomic_save",
    "is_temporary",
    "remove_stale_temporaries",
    "write_text_output",
]
