"""`pipeline run`: bring stages up to date, then say what happened and where to look."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from typing import TYPE_CHECKING

from vln3d.cli.args import command, command_flags, common, json_flag, remote_flag
from vln3d.cli.common import config_of, engine_of, print_json
from vln3d.errors import ConfigError, DataError, SourceError

if TYPE_CHECKING:
    from vln3d.pipeline.engine import Engine
    from vln3d.pipeline.runner import RunReport


def cmd_run(args: argparse.Namespace) -> int:
    from vln3d.pipeline.recheck import parse_amount
    from vln3d.pipeline.runner import run

    config = config_of(args)
    if args.keep:
        config = dataclasses.replace(config, run=dataclasses.replace(config.run, keep=tuple(args.keep)))
    if args.check is not None:
        if args.remote is None and not config.remote.url:
            raise ConfigError("--check: it checks what a run takes from a remote; give --remote URL too")
        share = parse_amount(args.check, "--check")
        if not isinstance(share, float):
            raise ConfigError(f"--check {args.check!r}: give the share of the units taken to recompute, 0.1 to 1.0")
        config = dataclasses.replace(config, remote=dataclasses.replace(config.remote, check=share))
    engine = engine_of(args, config)
    try:
        report = run(engine, stages=args.stage, force=args.force, dry=args.dry, keep_going=args.keep_going or None,
                     jobs=args.jobs, executor=args.executor, address=args.address,
                     progress=not (args.quiet or args.json), push=args.push)  # flags unset: the config's run options
    except (ConfigError, DataError, SourceError) as e:
        if not args.dry:
            raise
        return _preview(engine, args, e)  # no data root, a checkpoint not there: what the run would be, from the config
    if args.json:
        print_json(report.as_dict())
    else:
        _render_run(report, engine, command_flags(args))
    return 0 if report.ok and (report.pushed is None or report.pushed.ok) else 1


def _preview(engine: Engine, args: argparse.Namespace, why: Exception) -> int:
    from vln3d.experiments.preview import preview, render

    targets = list(args.stage) or [s.name for s in engine.pipeline.stages]
    p = preview(engine, engine.pipeline.ancestors(targets), str(why))
    if args.json:
        print_json(p.as_dict())
    else:
        print(render(p))
    return 0


LONG_FLAGS = 80  # longer flags are printed once before the hints that repeat them


def _render_run(report: RunReport, engine: Engine, flags: str) -> None:
    verb = "would run" if report.dry else "ran"
    w = max([18, *(len(s.stage) + 1 for s in report.stages)])
    remote = f" {'remote':>7}" if report.remote else ""
    print(f"{'stage':<{w}} {'parts':>6} {verb:>9} {'cached':>7}{remote} {'failed':>7} {'skipped':>8}")
    for s in report.stages:
        taken = f" {s.remote:>7}" if report.remote else ""
        print(f"{s.stage:<{w}} {s.partitions:>6} {s.ran:>9} {s.cached:>7}{taken} {s.failed:>7} {s.skipped:>8}"
              + (f"  ({s.note})" if s.note else ""))
    if report.remote:
        taken = sum(s.remote for s in report.stages)
        total = sum(s.partitions for s in report.stages)
        verb = "would come" if report.dry else "came"
        print(f"remote {report.remote}: {taken} of {total} units {verb} from it (the 'remote' column, "
              "counted in 'cached')")
        if report.pulled is not None and (report.pulled.sent or report.pulled.failed):
            print(report.pulled.line())
        if report.checked:
            good = sum(line.startswith("match") for line in report.checked)
            print(f"checked {len(report.checked)} units taken from it by recomputing them: {good} as recorded, "
                  f"{len(report.checked) - good} not used (computed here)")
        for f in (report.pulled.failed if report.pulled else [])[:10]:
            print(f"NOTE    {f}")
    if report.pushed is not None:
        print(report.pushed.line())
        for f in report.pushed.failed[:10]:
            print(f"FAILED  {f}")
    for unit, cause, more in _grouped(report.failures):
        print(f"FAILED  {unit}: {cause}" + (f"  (and {more} more units with the same cause)" if more else ""))
    for unit, cause in report.skipped[:20]:
        print(f"SKIPPED {unit}: {cause}")
    if len(report.skipped) > 20:
        print(f"SKIPPED ... and {len(report.skipped) - 20} more")
    for line in report.notes:
        print(f"NOTE    {line}")
    if report.dry:
        return
    state = "OK" if report.ok else f"{len(report.failures)} failed, {len(report.skipped)} skipped"
    print(f"\n{state}. Store: {engine.store_root}   manifests: {engine.manifests_root}"
          f" ({len(report.manifests_changed)} changed)   log: {report.log}")
    if len(flags) > LONG_FLAGS:  # said once, not on each hint (a run with several --set)
        print(f"The commands below take this run's flags:{flags}")
        flags = " …"
    print(f"Look at: `pipeline status{flags}`, `pipeline inspect{flags}` (every artifact)")
    done = [s for s in report.stages if s.ran + s.cached]
    if done:  # a unit that exists, of the last stage that has any
        last = engine.pipeline.stage(done[-1].stage)
        failed = {u for u, _ in report.failures + report.skipped}
        parts = [p for p in engine.partitions(last) if f"{last.name}@{p.id}" not in failed]
        if parts:
            unit = shlex.quote(f"{last.name}@{parts[0].id}")
            print(f"         `pipeline inspect {unit}{flags}` (one unit: stats, provenance, metrics)")
            if last.views:
                kinds = " ".join(f"--{k} {last.name}.{k}" for k in last.views)
                print(f"         `pipeline inspect {unit} {kinds}{flags}` (its pictures / exports)")
    preview = engine.root / "preview"
    if preview.is_dir():
        print(f"Pictures: {preview}/*.png (floor plans, viewpoints, navigation graph, an episode)")


def _grouped(failures: list[tuple[str, str]]) -> list[tuple[str, str, int]]:
    """Failures with the same cause (once the unit's own address is taken out of it) as one line:
    (first unit, its cause, how many more), in the order they came."""
    groups: dict[str, list[tuple[str, str]]] = {}
    for unit, cause in failures:
        stage = unit.split("@", 1)[0]
        key = stage + "\0" + cause.replace(unit, "<unit>").replace(unit.split("@", 1)[-1], "<partition>")
        groups.setdefault(key, []).append((unit, cause))
    return [(units[0][0], units[0][1], len(units) - 1) for units in groups.values()]


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    r = command(sub, "run", "bring stages up to date: compute what is not fresh, reuse what is, write manifests",
                    cmd_run)
    common(r)
    r.add_argument("--stage", action="append", default=[], help="run S and what it needs (repeatable)")
    r.add_argument("--jobs", "-j", type=int, help="worker processes (default 1)")
    r.add_argument("--executor", choices=["local", "ray"], help="scheduler (default local; ray: partitions as "
                                                                "Ray tasks; the store shared, or a --remote)")
    r.add_argument("--address", help="--executor ray: a running cluster's address (default: start a local one "
                                     "with --jobs CPUs)")
    r.add_argument("--keep-going", action="store_true", help="continue past failed partitions")
    r.add_argument("--keep", action="append", metavar="STAGE", help="store a transient stage's outputs "
                   "(project's point clouds; default: recorded, handed on, not stored; repeatable)")
    remote_flag(r, "read through it: a unit whose key it holds is fetched, not computed")
    r.add_argument("--check", metavar="FRACTION", help="--remote: recompute this share of the units taken from "
                   "it (0.1, 1.0) before trusting them; one whose outputs differ is not used but computed here "
                   "(default: the config's remote.check, 0)")
    r.add_argument("--push", action="store_true", help="send what this run computed to the remote")
    r.add_argument("--force", action="store_true", help="recompute the --stage stages (or all)")
    r.add_argument("--dry", action="store_true", help="show what would run, run nothing")
    json_flag(r, "the report")
