"""Subcommands of the ``lightproto`` command line, one module each (see :mod:`lightproto.cli`)."""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["SHIPPED_MODEL_NAMES", "add_model_argument", "add_option_argument", "detector_overrides"]

#: The names of :data:`lightproto.detector.model.SHIPPED_MODELS`, for the help texts: the
#: command line is built without importing the detector (``lightproto solve`` never loads
#: torch), so the names are written here and a test keeps them equal.
SHIPPED_MODEL_NAMES = ("default", "conv", "mobilenet", "mobilenet-finetuned")


def add_model_argument(parser: argparse.ArgumentParser | Any) -> None:
    """Add ``--model``: a shipped model's name (default ``default``) or a model file path."""
    names = ", ".join(repr(n) for n in SHIPPED_MODEL_NAMES)
    parser.add_argument("--model", default="default",
                        help=f"a shipped model ({names}) or a model file path (default: default)")


def add_option_argument(parser: argparse.ArgumentParser | Any) -> None:
    """Add the repeatable ``--set KEY=VALUE`` flag for :class:`~lightproto.DetectorOptions` overrides."""
    parser.add_argument(
        "--set", dest="options", action="append", default=[], metavar="KEY=VALUE",
        help="override a detector option (repeatable), e.g. --set similarity_threshold=0.5 "
             "--set 'categories=[\"mug\"]'; VALUE is JSON (null, numbers, lists) or a plain string",
    )


def detector_overrides(pairs: list[str], threads: int | None = None, solver: str | None = None) -> dict[str, Any]:
    """``Detector.load`` keyword overrides from ``--set`` pairs, ``--threads`` and ``--solver``.

    Args:
        pairs: ``KEY=VALUE`` strings; VALUE is parsed as JSON (lists become tuples), else
            kept as a string; the category-name options (``categories``, ``refine_categories``,
            ``refine_fixed_aspect``) also take a comma-separated list of names.
        threads: ``--threads``, or None.
        solver: ``--solver``, or None; it wins over ``--set solver=...``.

    Returns:
        Keyword arguments for :meth:`lightproto.Detector.load`.

    Raises:
        InputError: for a pair without ``=`` or a key that is not a detector option.

    Example:
        >>> detector_overrides(["similarity_threshold=0.5", "solver=colmap", "cross_category_iou=null"], 2)
        {'similarity_threshold': 0.5, 'solver': 'colmap', 'cross_category_iou': None, 'threads': 2}
        >>> detector_overrides(["categories=mug,bowl", "refine_categories=can"], solver="usac")
        {'categories': ('mug', 'bowl'), 'refine_categories': ('can',), 'solver': 'usac'}
    """
    from ..detector import DetectorOptions
    from ..detector.options import CATEGORY_LISTS
    from ..errors import InputError

    known = DetectorOptions.field_names()
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise InputError(f"--set must be KEY=VALUE, got {pair!r}")
        if key not in known:
            raise InputError(f"--set {key}: not a detector option; options are {', '.join(known)}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
        if key in CATEGORY_LISTS and isinstance(out[key], str):
            out[key] = tuple(c.strip() for c in out[key].split(",") if c.strip())
        if isinstance(out[key], list):
            out[key] = tuple(out[key])
    if threads is not None:
        out["threads"] = threads
    if solver is not None:
        out["solver"] = solver
    return out
