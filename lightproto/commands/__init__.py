"""Subcommands of the ``lightproto`` command line, one module each (see :mod:`lightproto.cli`)."""
