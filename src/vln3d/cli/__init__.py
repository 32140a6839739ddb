"""The `pipeline` command: one module per command group, each handler one API call and a message.

Exit codes: 0 success; 1 the command worked but found a problem (failed units, not fresh
under --strict, corrupt objects, a machine's state such as a full disk); 2 bad usage, config or input.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from vln3d.cli import data, download, export, nav, remote, report, run, store
from vln3d.cli.args import build_parser, merge_top_level
from vln3d.errors import Vln3dError, describe_os_error
from vln3d.log import ROOT, configure
from vln3d.progress import QUIET_ENV

# The command modules, in the order of `pipeline --help`: each adds its commands and their handlers
# (``add_parsers(sub)``, through :func:`vln3d.cli.args.command`). A new command is a function in one.
COMMAND_MODULES = (run, report, remote, store, export, data, nav, download)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `pipeline` console script."""
    args = build_parser(COMMAND_MODULES).parse_args(argv)
    try:
        args = merge_top_level(args)
    except Vln3dError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    quiet_before = os.environ.get(QUIET_ENV)
    if args.quiet:  # every progress line, in this process and in the workers and training it starts
        os.environ[QUIET_ENV] = "1"
    handler = configure(args.verbose, args.quiet)
    try:
        return _dispatch(args)
    finally:
        logging.getLogger(ROOT).removeHandler(handler)
        if quiet_before is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = quiet_before


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return args.handler(args)
    except Vln3dError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished partitions are kept; rerun to resume", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `pipeline status | head`: the reader has gone, nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:
        line = describe_os_error(e, "a file")
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
