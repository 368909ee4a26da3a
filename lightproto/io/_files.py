"""Reading a file's bytes once, with the error messages of the image readers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import InputError
from ..validation import as_path

__all__ = ["read_bytes"]


def read_bytes(path: Any, name: str = "path") -> tuple[Path, bytes]:
    """The whole file in one read: ``(path, data)``.

    Raises:
        InputError: naming the path, if it is missing, a directory or unreadable.
    """
    p = as_path(path, name)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{name} must be an existing image file, got {str(p)!r} (no such file)") from None
    except IsADirectoryError:
        raise InputError(f"{name} must be an image file, got {str(p)!r} (a directory)") from None
    except PermissionError:
        raise InputError(f"{name} must be a readable image file, got {str(p)!r} (permission denied)") from None
    except OSError as exc:
        raise InputError(f"{name} must be a readable image file, got {str(p)!r} ({exc.strerror or exc})") from None
    return p, data
