"""Validation shared by the solver options dataclasses: a bounds table per class.

Each options class lists its numeric fields in a ``BOUNDS`` table of :class:`Interval`
entries, its boolean fields in ``FLAGS`` and its string fields in ``CHOICES``;
``__post_init__`` calls :func:`validate_options`. The tables are data, so a test can walk
them and generate a bad value for every field (STYLE.md §3.4).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

from ..validation import C_INT_MAX, check_bool, check_choice, check_range

__all__ = ["Interval", "validate_options", "C_INT_MAX"]


class Interval(NamedTuple):
    """Allowed values of one numeric option field."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    optional: bool = False  # None is allowed


def validate_options(
    obj: Any,
    bounds: Mapping[str, Interval],
    flags: tuple[str, ...] = (),
    choices: Mapping[str, tuple[str, ...]] | None = None,
) -> None:
    """Check every listed field of a frozen options dataclass; coerce integers to int.

    Integer fields whose interval has no upper bound are bounded by
    :data:`lightproto.validation.C_INT_MAX` (the C ``int`` the backends take).

    Raises:
        InputError: naming the first field that is out of its bounds, not a bool, or
            not one of its choices.
    """
    for name, b in bounds.items():
        v = getattr(obj, name)
        if v is None and b.optional:
            continue
        high = C_INT_MAX if b.integer and b.high is None else b.high
        check_range(name, v, b.low, high, b.low_open, b.high_open, b.integer)
        object.__setattr__(obj, name, int(v) if b.integer else float(v))
    for name in flags:
        v = getattr(obj, name)
        check_bool(name, v)
    for name, allowed in (choices or {}).items():
        check_choice(name, getattr(obj, name), allowed)
