"""Process-wide settings that lightproto changes only while one of its calls runs.

Some settings lightproto needs exist only once per process: the BLAS thread count
(threadpoolctl) and OpenCV's log level. A plain "save, set, restore" context is wrong as
soon as two threads use it: the second one saves the value the first one set, and if it
leaves last it restores *that*, so the host application keeps lightproto's value for
good. :class:`SharedSetting` keeps one saved value for all threads instead:

- the first caller to enter while the setting is not in force saves the host's value and
  applies lightproto's; it *owns* the change;
- callers entering while it is in force change nothing;
- the owner restores the saved value when its outermost context exits, even if other
  callers are still inside (they then run with the host's value, which costs speed, never
  correctness); the next caller to enter applies it again.

The owner restores in its own thread on purpose: some BLAS builds ignore a thread-count
change made from a worker thread (observed with scipy-openblas:
``openblas_set_num_threads`` from a thread other than the main one is a no-op), so
handing the restore to whichever thread leaves last could leave the limit in force.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["SharedSetting"]


class SharedSetting:
    """A process-wide setting applied while any caller is inside (see the module docstring).

    Use the instance itself as a context manager; it is reentrant and thread-safe.

    Args:
        apply: changes the setting and returns a function that restores the value it
            found.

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
        self._depth = threading.local()  # nesting of this thread's contexts
        self._owner: int | None = None  # the thread that applied the setting now in force
        self._restore: Callable[[], object] | None = None

    def __enter__(self) -> None:
        with self._lock:
            self._depth.n = getattr(self._depth, "n", 0) + 1
            if self._owner is None:
                self._restore = self._apply()
                self._owner = threading.get_ident()

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._depth.n -= 1
            if self._depth.n == 0 and self._owner == threading.get_ident():
                restore, self._restore, self._owner = self._restore, None, None
                if restore is not None:
                    restore()
