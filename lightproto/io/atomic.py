"""Atomic file writing: a file appears complete or not at all.

The data goes to a hidden temporary file beside the target (``.<stem>.<8 chars>.tmp<suffix>``)
that is renamed onto it. What the rename would get wrong is handled first:

- a symbolic link is written *through*: the temporary file goes beside the file the link
  points to and replaces that file, so the link stays a link;
- a target that exists and is not a regular file (``/dev/null``, a FIFO, a terminal) is
  written directly, since replacing a device with a file is never what was meant;
- an existing file keeps its permission bits; a new file gets ``0o666`` less the umask,
  as ``open()`` would give it (the umask is applied by the kernel, never read or changed).

A process killed mid-write leaves its temporary file behind; :func:`is_temporary` tells
such names apart and :func:`remove_stale_temporaries` clears old ones from a folder.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import stat
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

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

_NEW_FILE_MODE = 0o666  # less the umask, applied by the kernel at creation
# ``.<stem>.<8 chars>.tmp<suffix>``: 8 hex digits now, [a-z0-9_] as tempfile.mkstemp named them before
_TEMP_NAME = re.compile(r"^\..*\.[a-z0-9_]{8}\.tmp(\.[^.]*)?$")


def is_temporary(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is named like a temporary file of these atomic writes.

    Example:
        >>> is_temporary("out/.IMG_0001.3f2a9c01.tmp.json"), is_temporary("out/IMG_0001.json")
        (True, False)
    """
    return bool(_TEMP_NAME.match(Path(path).name))


def remove_stale_temporaries(folder: str | os.PathLike[str], min_age_s: float = 300.0) -> list[Path]:
    """Delete temporary files that interrupted atomic writes left in ``folder``.

    Only regular files named as :func:`is_temporary` says and not modified for
    ``min_age_s`` seconds are removed, so a concurrent writer's live temporary file is
    kept. A missing folder is not an error.

    Returns:
        The removed paths.
    """
    removed: list[Path] = []
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for e in entries:
        if not _TEMP_NAME.match(e.name):
            continue
        try:
            st = e.stat(follow_symlinks=False)
            if stat.S_ISREG(st.st_mode) and now - st.st_mtime >= min_age_s:
                os.unlink(e.path)
                removed.append(Path(e.path))
        except OSError:
            continue
    return removed


def _resolve(target: Path) -> tuple[Path, os.stat_result | None]:
    """The file to write (a symlink's final target) and its stat, None if it does not exist."""
    if target.is_symlink():
        target = Path(os.path.realpath(target))
    try:
        return target, os.stat(target)
    except FileNotFoundError:
        return target, None


def _create_temporary(target: Path) -> Path:
    for _ in range(100):
        tmp = target.parent / f".{target.stem}.{secrets.token_hex(4)}.tmp{target.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _NEW_FILE_MODE)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name beside {target}")  # pragma: no cover


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary file keeps the target's suffix, so writers that pick the format
    from the extension (``cv2.imwrite``) work. On an exception the temporary file is
    removed and ``path`` is left untouched. Symlinks, special files and permissions are
    handled as the module docstring says (a special file is yielded itself).
    """
    target, st = _resolve(Path(path))
    if st is not None and not stat.S_ISREG(st.st_mode):
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(21, "Is a directory", str(path))
        yield target  # a device or FIFO: written in place
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = _create_temporary(target)
    try:
        if st is not None:
            os.chmod(tmp_path, stat.S_IMODE(st.st_mode))
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file for writing that replaces ``path`` when the block succeeds."""
    encoding = None if "b" in mode else "utf-8"
    with atomic_path(path) as tmp:
        with open(tmp, mode, encoding=encoding) as f:
            yield f
            f.flush()
            if stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                os.fsync(f.fileno())


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_save(path: str | os.PathLike[str], save: Callable[[Path], object]) -> None:
    """Call ``save(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        save(tmp)


def write_text_output(path: str | os.PathLike[str], text: str) -> None:
    """Write a command's text output: ``-`` is standard output, anything else an atomic file write."""
    if os.fspath(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    atomic_write_text(path, text)
