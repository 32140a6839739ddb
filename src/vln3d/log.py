"""Logging as the ecosystem does it: library code logs to ``logging.getLogger("vln3d.<part>")``
and never configures handlers; the CLI maps ``--quiet`` / ``-v`` / ``-vv`` to levels
(:func:`configure`), and a run's log file is one more handler (vln3d.pipeline.runlog).

Levels: WARNING by default (what a user must see that is not the command's output), INFO with
``-v`` (what the engine does: each stage's counts, units taken from a remote, checks), DEBUG with
``-vv`` (every unit); ``--quiet`` leaves errors only.
"""

from __future__ import annotations

import logging
import sys

ROOT = "vln3d"
DETAIL = "vln3d_detail"  # a record's extra: long detail (a traceback) that stderr shows only at DEBUG
logging.getLogger(ROOT).addHandler(logging.NullHandler())  # a library: silent unless an app configures it


def get(name: str) -> logging.Logger:
    """The logger of one part of vln3d (``vln3d.<name>``)."""
    return logging.getLogger(f"{ROOT}.{name}")


def level_of(verbose: int, quiet: bool) -> int:
    """The level ``-v`` given ``verbose`` times and ``--quiet`` mean."""
    if quiet:
        return logging.ERROR
    return {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)


def configure(verbose: int = 0, quiet: bool = False) -> logging.Handler:
    """What the CLI does once: vln3d's records at the chosen level to stderr, one line each."""
    root = logging.getLogger(ROOT)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    level = level_of(verbose, quiet)
    handler.setLevel(level)
    handler.addFilter(lambda r: level <= logging.DEBUG or not getattr(r, DETAIL, False))
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)  # the handlers choose: the run's file takes INFO whatever stderr shows
    return handler
