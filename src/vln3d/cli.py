"""The `pipeline` command's handlers: each makes one API call and renders it (the flags: cli_args).

Exit codes: 0 success; 1 the command worked but found a problem (failed units, not fresh
under --strict, corrupt objects); 2 bad usage, config or input.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

import orjson

from vln3d import download_cli, nav_cli
from vln3d.cli_args import build_parser, command_flags, merge_top_level
from vln3d.cli_render import unit_text, units_text
from vln3d.config import Config, apply_overrides, load_config
from vln3d.errors import Vln3dError, describe_os_error
from vln3d.pipeline import inspect as insp
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.runner import RunReport, run
from vln3d.pipeline.status import status
from vln3d.progress import QUIET_ENV
from vln3d.store.maintenance import gc, verify


def _config(args: argparse.Namespace) -> Config:
    """The config file, then --set overrides, then --pipeline."""
    config = apply_overrides(load_config(args.config), args.set)
    if args.pipeline:
        config = dataclasses.replace(config, run=dataclasses.replace(config.run, pipeline=args.pipeline))
    return config


def _engine(args: argparse.Namespace, config: Config | None = None) -> Engine:
    return Engine.from_config(config or _config(args), store=args.store, manifests=args.manifests,
                              data_root=args.data_root, scans=getattr(args, "scan", ()),
                              viewpoints=getattr(args, "viewpoint", ()))


def _print_json(obj: object) -> None:
    sys.stdout.write(orjson.dumps(obj, option=orjson.OPT_INDENT_2).decode() + "\n")


def cmd_run(args: argparse.Namespace) -> int:
    config = _config(args)
    engine = _engine(args, config)
    report = run(engine, stages=args.stage, force=args.force, dry=args.dry, keep_going=args.keep_going or None,
                 jobs=args.jobs, executor=args.executor, address=args.address,
                 progress=not (args.quiet or args.json))  # flags left unset: the config's run options
    if args.json:
        _print_json(report.as_dict())
    else:
        _render_run(report, engine, command_flags(args))
    return 0 if report.ok else 1


def _render_run(report: RunReport, engine: Engine, flags: str) -> None:
    verb = "would run" if report.dry else "ran"
    w = max([18, *(len(s.stage) + 1 for s in report.stages)])
    print(f"{'stage':<{w}} {'parts':>6} {verb:>9} {'cached':>7} {'failed':>7} {'skipped':>8}")
    for s in report.stages:
        print(f"{s.stage:<{w}} {s.partitions:>6} {s.ran:>9} {s.cached:>7} {s.failed:>7} {s.skipped:>8}"
              + (f"  ({s.note})" if s.note else ""))
    for unit, cause, more in _grouped(report.failures):
        print(f"FAILED  {unit}: {cause}" + (f"  (and {more} more units with the same cause)" if more else ""))
    for unit, cause in report.skipped[:20]:
        print(f"SKIPPED {unit}: {cause}")
    if len(report.skipped) > 20:
        print(f"SKIPPED ... and {len(report.skipped) - 20} more")
    if report.dry:
        return
    state = "OK" if report.ok else f"{len(report.failures)} failed, {len(report.skipped)} skipped"
    print(f"\n{state}. Store: {engine.store_root}   manifests: {engine.manifests_root}"
          f" ({len(report.manifests_changed)} changed)   log: {report.log}")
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


def cmd_status(args: argparse.Namespace) -> int:
    engine = _engine(args)
    rows = status(engine, stages=args.stage)
    if args.json:
        _print_json({"stages": [r.as_dict(detail=args.detail) for r in rows],
                     "problems": [{"scan": s, "viewpoint": v, "cause": c} for s, v, c in engine.problems]})
    else:
        w = max([18, *(len(r.stage) + 1 for r in rows)])
        print(f"{'stage':<{w}} {'scan':<16} {'state':<8} {'fresh':>6} {'stale':>6} {'missing':>8}  cause")
        for r in rows:
            causes = "; ".join(f"{c} (x{n})" for c, n in r.causes.most_common(3))
            print(f"{r.stage:<{w}} {r.scan:<16} {r.state:<8} {r.fresh:>6} {r.stale:>6} {r.missing:>8}  {causes}")
            if args.detail:
                for u in r.units:
                    if u["state"] != "FRESH":
                        print(f"    {u['state']:<8} {u['unit']}: {u['cause']}")
    problems = engine.problems
    if problems and not args.json:
        print(f"dataset problems ({len(problems)}):")
        for scan, vp, why in problems[:20]:
            print(f"    dataset@{scan} {vp!r}: {why}")
    fresh = all(r.state == "FRESH" for r in rows) and not problems
    return 1 if args.strict and not fresh else 0


def cmd_dag(args: argparse.Namespace) -> int:
    rows = _engine(args).pipeline.describe()
    if args.json:
        _print_json(rows)
        return 0
    for r in rows:
        ins = ", ".join(f"{k}<-{v}" for k, v in r["inputs"].items()) or "(no stage inputs)"
        src = f"  sources: {', '.join(r['sources'])}" if r["sources"] else ""
        print(f"{r['stage']} v{r['version']} [{r['per']}]  {ins}{src}")
        print(f"    -> {', '.join(f'{k}: {v}' for k, v in r['outputs'].items())}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    engine = _engine(args)
    if not args.target:
        rows = insp.overview(engine)
        if args.json:
            _print_json(rows)
            return 0
        for r in rows:
            print(f"{r['stage']} v{r['version']} [{r['per']}] {r['partitions']} partitions  {r['doc']}")
            for name, o in r["outputs"].items():
                print(f"    {name:<14} {o['declared']:<32} e.g. shape {o['example_shape']}  "
                      f"{o['artifacts']} artifacts, {o['bytes'] / 1e6:.2f} MB")
        return 0
    if args.png or args.ply:
        for kind, path in (("png", args.png), ("ply", args.ply)):
            if path:
                print(f"wrote {insp.render_view(engine, args.target, kind, path)} ({args.target})")
        return 0
    if args.target.startswith("sha256:"):
        _print_json(insp.object_detail(engine, args.target))
        return 0
    units = insp.listing(engine, args.target)
    if units is not None:
        if args.json:
            _print_json(units)
        else:
            print(units_text(units))
        return 0
    detail = insp.unit_detail(engine, args.target)
    if args.json:
        _print_json(detail)
    else:
        print(unit_text(detail))
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    engine = _engine(args)
    if not engine.store_root.is_dir():
        raise Vln3dError(f"store {engine.store_root} does not exist (--store, $VLN3D_STORE): nothing to verify")
    rep = verify(engine.store_root, engine.manifests_root)
    if args.json:
        _print_json(rep.as_dict())
    else:
        print(f"{rep.objects} objects, {rep.records} run records checked")
        for c in rep.corrupt:
            print(f"CORRUPT {c}")
        for m in rep.missing:
            print(f"MISSING {m}")
        if rep.absent_records:
            print(f"note: {len(rep.absent_records)} manifest entries have no run record in this store")
        print("OK" if rep.ok else "FAILED")
    return 0 if rep.ok else 1


def cmd_gc(args: argparse.Namespace) -> int:
    engine = _engine(args)
    rep = gc(engine.store_root, engine.manifests_root, dry=args.dry, wait=args.wait)
    if args.json:
        _print_json(rep.as_dict())
    else:
        verb = "would remove" if args.dry else "removed"
        print(f"{verb} {len(rep.removed)} objects ({rep.bytes / 1e6:.2f} MB), {rep.tmp_removed} stale temp files")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from vln3d.data.synthetic.generate import SynthParams, generate

    try:
        w, h = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        raise Vln3dError(f"--resolution {args.resolution!r}: write WIDTHxHEIGHT, e.g. 1280x1024") from None
    p = SynthParams(scans=args.scans, seed=args.seed, width=w, height=h, episodes_per_scan=args.episodes)
    if args.realism:
        p = p.realistic()
    try:
        scans = generate(Path(args.out), p)
    except FileExistsError as e:
        raise Vln3dError(str(e)) from None
    n_vp = sum(int(s.placed.included.sum()) for s in scans)
    print(f"wrote {len(scans)} scans, {n_vp} viewpoints, {sum(len(s.episodes) for s in scans)} episodes to "
          f"{args.out}\nrun them: pipeline run --data-root {args.out}\npictures: {args.out}/preview/*.png")
    return 0


def cmd_check_data(args: argparse.Namespace) -> int:
    from vln3d.data.check import check_scan
    from vln3d.data.connectivity import misnamed_graphs, scans_on_disk

    root = Path(args.data_root)
    conn = Path(args.connectivity_dir) if args.connectivity_dir else root / "connectivity"
    scans = args.scan or scans_on_disk(root, conn)
    if not scans:
        raise Vln3dError(f"no scans under {root / 'v1' / 'scans'} have a graph in {conn}{misnamed_graphs(conn)}")
    reports = [check_scan(root, s, conn, decode=not args.headers_only, progress=not args.json) for s in scans]
    if args.json:
        _print_json([{"scan": r.scan, "ok": r.ok, "conf": r.conf, "graph": r.graph,
                      "viewpoints": len(r.viewpoints), "problems": [m for v in r.viewpoints for m in v.messages()]}
                     for r in reports])
    else:
        for r in reports:
            bad = [v for v in r.viewpoints if not v.ok]
            print(f"{r.scan}: {'OK' if r.ok else 'PROBLEMS'}  {len(r.viewpoints) - len(bad)}/{len(r.viewpoints)} "
                  "viewpoints complete")
            for line in [r.graph, r.conf, *(m for v in bad for m in v.messages())]:
                if line:
                    print(f"    {line}")
    return 0 if all(r.ok for r in reports) else 1


def cmd_export(args: argparse.Namespace) -> int:
    from vln3d.export_cli import cmd_export as export

    return export(args, _engine(args))


def cmd_init_backbone(args: argparse.Namespace) -> int:
    from vln3d.models.resnet import write_random_checkpoint

    try:
        dim = write_random_checkpoint(args.name, args.seed, args.out)
    except ValueError as e:
        raise Vln3dError(f"--name: {e}") from None
    print(f"wrote a randomly initialised {args.name} (seed {args.seed}, {dim}-d features) to {args.out}")
    return 0


COMMANDS = {"init-backbone": cmd_init_backbone,
            "export": cmd_export, "run": cmd_run, "status": cmd_status, "dag": cmd_dag, "inspect": cmd_inspect,
            "verify": cmd_verify, "gc": cmd_gc, "synth": cmd_synth, "check-data": cmd_check_data, **nav_cli.COMMANDS,
            **download_cli.COMMANDS}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `pipeline` console script."""
    args = merge_top_level(build_parser().parse_args(argv))
    quiet_before = os.environ.get(QUIET_ENV)
    if args.quiet:  # every progress line, in this process and in the workers and training it starts
        os.environ[QUIET_ENV] = "1"
    try:
        return _dispatch(args)
    finally:
        if quiet_before is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = quiet_before


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return COMMANDS[args.command](args)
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
