"""The ``lightproto`` command: ``lightproto detect|evaluate|synth|train|calibrate|solve ...``.

Each subcommand lives in its own module of :mod:`lightproto.commands` and provides
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``. Command modules
import their heavy dependencies (torch, the detector) inside ``run`` so that
``lightproto --help`` is instant.

A :class:`~lightproto.errors.LightprotoError` becomes one line ``error: ...`` on
stderr and exit code 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from . import __version__
from .errors import LightprotoError

__all__ = ["main", "console_main", "build_parser", "COMMANDS"]

#: Subcommand name -> module under lightproto.commands (present ones only are listed).
COMMANDS: dict[str, str] = {
    "solve": "lightproto.commands.solve",
    "evaluate": "lightproto.commands.evaluate",
    "synth": "lightproto.commands.synth",
    "train": "lightproto.commands.train",
    "detect": "lightproto.commands.detect",
    "calibrate": "lightproto.commands.calibrate",
}


def _available_commands() -> dict[str, ModuleType]:
    mods = {}
    for name, path in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:  # a real missing dependency inside the module: surface it
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="lightproto",
        description="Category-level object detection and 9D pose from one RGB image.",
    )
    parser.add_argument("--version", action="version", version=f"lightproto {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _available_commands().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 2 error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except LightprotoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def console_main() -> None:
    """The ``lightproto`` console script: :func:`main`, then an exit without the interpreter's teardown.

    Once the command has returned, its files are closed (the commands write them
    atomically) and its output is flushed here, the ``atexit`` handlers run as in a normal
    exit (logging, multiprocessing and temporary-directory clean-up), and then the process
    ends with ``os._exit``. What that skips is the module teardown of torch, OpenCV and
    their thread pools: 0.4-0.5 s of a 2.6-2.9 s ``lightproto detect IMAGE``, spent after
    the answer was printed (``benchmarks/cold_start.py``). :func:`main` itself returns
    normally, for programs and tests that call it.

    Before any command runs (so before torch loads), ``OMP_WAIT_POLICY`` defaults to
    ``PASSIVE`` unless the environment sets it. Torch's OpenMP threads otherwise spin after
    each layer, and on a 2-core machine that spinning takes the core from the solver thread
    that ``lightproto detect FOLDER`` runs beside the next image's features
    (``Detector.detect_many``): the overlap gave 1.14x the images per second of a plain loop
    with spinning threads and 1.52x with passive ones (README, "Speed").
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed or broken pipe: the normal exit would fail the same way
        code = code or 1
    atexit._run_exitfuncs()  # Python has no public call for "run the exit handlers now"
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()
