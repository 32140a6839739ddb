"""`pipeline push` and `pipeline pull`: a store's units to and from a remote cache."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from vln3d.cli.args import command, common, json_flag, remote_flag
from vln3d.cli.common import engine_of, print_json

if TYPE_CHECKING:
    from vln3d.pipeline.sync import SyncReport


def cmd_push(args: argparse.Namespace) -> int:
    from vln3d.pipeline.sync import push

    engine = engine_of(args, read_only=True)
    report = push(engine, args.stage, progress=not (args.quiet or args.json))
    return _render(report, args)


def cmd_pull(args: argparse.Namespace) -> int:
    from vln3d.pipeline.sync import pull

    engine = engine_of(args)  # a new store builds its dataset (the keys are made from its files)
    report = pull(engine, args.stage, progress=not (args.quiet or args.json))
    return _render(report, args)


def _render(report: SyncReport, args: argparse.Namespace) -> int:
    from vln3d.pipeline.states import Direction

    if args.json:
        print_json(report.as_dict())
    else:
        print(report.transfer.line())
        for f in report.transfer.failed[:20]:
            print(f"FAILED  {f}")
        if len(report.transfer.failed) > 20:
            print(f"FAILED  ... and {len(report.transfer.failed) - 20} more")
        if report.not_fresh:
            verb = "here" if report.transfer.direction is Direction.PUSH else "here or on the remote"
            print(f"{len(report.not_fresh)} units are not fresh {verb} and were left out, e.g. {report.not_fresh[0]}")
        if report.manifests_changed:
            print(f"wrote {len(report.manifests_changed)} manifest{'s' if len(report.manifests_changed) != 1 else ''}: "
                  "`pipeline status`, `export` and FeatureStore read the pulled units (what stayed on the remote "
                  "is fetched, or recomputed, only when a run needs it)")
        print("OK" if report.ok else "FAILED")
    return 0 if report.ok else 1


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    for name, text, handler in (
            ("push", "send the fresh units of the --stage stages and what they need to the remote cache", cmd_push),
            ("pull", "fetch the --stage stages' units from the remote cache (and the records of what "
                     "they need: not their objects)", cmd_pull)):
        x = command(sub, name, text, handler)
        common(x)
        x.add_argument("--stage", action="append", default=[], help="only S and what it needs (repeatable)")
        remote_flag(x, "the remote cache")
        json_flag(x, "the report")
