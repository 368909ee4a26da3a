"""A two-stage pipeline: compute ``fn(item)`` for the next items in a background thread.

:meth:`lightproto.Detector.detect_many` and ``lightproto detect`` use it to decode the next
image and run the feature backend on it while the solvers work on the current one: torch,
OpenCV and numpy release the GIL in their kernels, so on two cores the stages overlap.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

__all__ = ["Outcome", "prefetch"]

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Outcome(Generic[T, R]):
    """One item and what ``fn`` made of it: a value, or the exception it raised."""

    item: T
    value: R | None = None
    error: BaseException | None = None

    def get(self) -> R:
        """The value; re-raises the exception ``fn`` raised on this item."""
        if self.error is not None:
            raise self.error
        return self.value  # type: ignore[return-value]


_DONE = object()


def prefetch(items: Iterable[T], fn: Callable[[T], R], depth: int = 1) -> Iterator[Outcome[T, R]]:
    """``Outcome(item, fn(item))`` for each item, in order, computed up to ``depth`` items ahead.

    A background thread pulls ``items`` and applies ``fn``; a queue of ``depth`` bounds
    how many results wait (memory stays that of ``depth + 2`` items). An exception of
    ``fn`` is delivered with its item and the pipeline goes on; one raised by ``items``
    itself ends it and is re-raised here. Closing the iterator early stops the thread.
    ``depth = 0`` runs ``fn`` in the caller's thread, one item at a time.

    Args:
        items: any iterable (consumed in the background thread when ``depth > 0``).
        fn: the first stage; it must be safe to run beside the caller's own work.
        depth: results computed ahead, >= 0.

    Yields:
        :class:`Outcome` per item, in the order of ``items``.

    Example:
        >>> [o.get() for o in prefetch(range(4), lambda x: x * x)]
        [0, 1, 4, 9]
        >>> [type(o.error).__name__ for o in prefetch([1, 0], lambda x: 1 // x)]
        ['NoneType', 'ZeroDivisionError']
    """
    if depth <= 0:
        for item in items:
            yield _run(fn, item)
        return
    results: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(x: object) -> bool:
        while not stop.is_set():
            try:
                results.put(x, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if stop.is_set() or not put(_run(fn, item)):
                    return
        except BaseException as exc:  # the iterable itself failed: hand it over, then end
            put(_Failure(exc))
            return
        put(_DONE)

    thread = threading.Thread(target=work, name="lightproto-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            got = results.get()
            if got is _DONE:
                return
            if isinstance(got, _Failure):
                raise got.error
            yield got  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()


@dataclass(frozen=True)
class _Failure:
    error: BaseException


def _run(fn: Callable[[T], R], item: T) -> Outcome[T, R]:
    try:
        return Outcome(item, fn(item))
    except Exception as exc:  # delivered with its item; the caller decides
        return Outcome(item, None, exc)
