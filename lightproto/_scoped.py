"""Process-wide settings that lightproto changes only while one of its calls runs.

Some settings lightproto needs exist only once per process: the BLAS thread count
(threadpoolctl) and OpenCV's log level. A plain "save, set, restore" context is wrong
as soon as two threads use it: the second saves the value the first one set, and the
last one out restores *that*, so the host application is left with lightproto's value
for good. :class:`SharedSetting` counts the callers inside instead: the first one in
saves the host's value and applies lightproto's, the last one out restores the saved
value exactly.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["SharedSetting"]


class SharedSetting:
    """A reference-counted process-wide setting (see the module docstring).

    Args:
        apply: changes the setting and returns a function that restores the value it
            found; called by the first caller that enters.

    Example:
        >>> state = {"level": 3}
        >>> def quiet():
        ...     old, state["level"] = state["level"], 0
        ...     return lambda: state.update(level=old)
        >>> silent = SharedSetting(quiet)
        >>> with silent:
        ...     with silent:
        ...         state["level"]
        0
        >>> state["level"]
        3
    """

    def __init__(self, apply: Callable[[], Callable[[], object]]) -> None:
        self._apply = apply
        self._lock = threading.Lock()
        self._users = 0
        self._restore: Callable[[], object] | None = None

    def __enter__(self) -> None:
        with self._lock:
            if self._users == 0:
                self._restore = self._apply()
            self._users += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._users -= 1
            if self._users == 0 and self._restore is not None:
                restore, self._restore = self._restore, None
                restore()
