"""The `pipeline` command: each handler parses, makes one API call, renders.

Exit codes: 0 success; 1 the command worked but found a problem (failed units, not fresh
under --strict, corrupt objects); 2 bad usage, config or input.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import orjson

from vln3d import download_cli
from vln3d.config import Config, apply_overrides, load_config
from vln3d.errors import Vln3dError, describe_os_error
from vln3d.nav import cli as nav_cli
from vln3d.pipeline import inspect as insp
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.runner import RunReport, run
from vln3d.pipeline.status import status
from vln3d.store.maintenance import gc, verify


def _common(p: argparse.ArgumentParser, partitions: bool = True) -> None:
    p.add_argument("--config", help="YAML/TOML config (default: built-in defaults)")
    p.add_argument("--store", help="artifact store (default: $VLN3D_STORE, else ./store)")
    p.add_argument("--manifests", help="lock-file folder (default: ./manifests)")
    p.add_argument("--data-root", help="dataset root (Matterport3D layout)")
    p.add_argument("--pipeline", help="pipeline as module:attr (default: the vln3d stages)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, e.g. dataset.synthetic.scans=2 (repeatable)")
    if partitions:
        p.add_argument("--scan", action="append", default=[], help="restrict to a scan (repeatable)")
        p.add_argument("--viewpoint", action="append", default=[],
                       help="restrict per-viewpoint stages to a viewpoint (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pipeline", description=__doc__.split("\n", 1)[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="bring stages up to date")
    _common(r)
    r.add_argument("--stage", action="append", default=[], help="run S and what it needs (repeatable)")
    r.add_argument("--jobs", "-j", type=int, help="worker processes (default 1)")
    r.add_argument("--executor", choices=["local", "ray"], help="scheduler (default local; ray: partitions as "
                                                                "Ray tasks, the store on a shared filesystem)")
    r.add_argument("--address", help="--executor ray: a running cluster's address (default: start a local one "
                                     "with --jobs CPUs)")
    r.add_argument("--keep-going", action="store_true", help="continue past failed partitions")
    r.add_argument("--force", action="store_true", help="recompute the --stage stages (or all)")
    r.add_argument("--dry", action="store_true", help="show what would run, run nothing")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.add_argument("--json", action="store_true", help="print the report as JSON")
    s = sub.add_parser("status", help="FRESH / STALE(cause) / MISSING per stage and scan")
    _common(s)
    s.add_argument("--stage", action="append", default=[])
    s.add_argument("--json", action="store_true")
    s.add_argument("--strict", action="store_true", help="exit 1 unless everything is FRESH")
    s.add_argument("--detail", action="store_true", help="one line per unit that is not FRESH")
    d = sub.add_parser("dag", help="the stages and their inputs, in order")
    _common(d, partitions=False)
    d.add_argument("--json", action="store_true")
    i = sub.add_parser("inspect", help="stored artifacts; one unit or object in detail")
    _common(i, partitions=False)
    i.add_argument("target", nargs="?", help="stage@scan/viewpoint, stage@scan, stage@* or sha256:... "
                   "(with --png/--ply a bare stage name means its first unit)")
    i.add_argument("--json", action="store_true")
    i.add_argument("--png", type=Path, help="write the unit's picture (e.g. voxelize: bird's-eye + 3D view)")
    i.add_argument("--ply", type=Path, help="export the unit's points (project) or voxel centres (voxelize)")
    v = sub.add_parser("verify", help="re-hash every object; exit 1 on corrupt or missing ones")
    _common(v, partitions=False)
    v.add_argument("--json", action="store_true")
    g = sub.add_parser("gc", help="remove objects no run record or manifest references")
    _common(g, partitions=False)
    g.add_argument("--dry", action="store_true", help="list what would be removed, remove nothing")
    g.add_argument("--wait", action="store_true", help="wait for running `pipeline run`s to end (default: refuse)")
    g.add_argument("--json", action="store_true")
    e = sub.add_parser("export", help="write artifacts in formats other codebases read")
    _common(e, partitions=False)
    e.add_argument("what", choices=["features", "trajectories", "navigator", "rgb"],
                   help="features: F_sem of every encoded viewpoint (HDF5); trajectories: the trained "
                        "navigator's greedy trajectories of one split (leaderboard JSON); navigator: its "
                        "weights (safetensors, for train_navigator.init_weights); rgb: the rgb_features "
                        "store as an R2R feature TSV (ResNet-152-imagenet.tsv format)")
    e.add_argument("--format", choices=["hdf5", "json"], help="hdf5 for features, json for trajectories")
    e.add_argument("--split", help="trajectories: the evaluation split (e.g. val_unseen)")
    e.add_argument("--out", required=True, type=Path)
    b = sub.add_parser("init-backbone", help="write a randomly initialised ResNet checkpoint (tests, smoke runs; "
                                             "real runs use torchvision's ImageNet checkpoint)")
    b.add_argument("--name", default="resnet18", help="resnet18 / 34 / 50 / 101 / 152")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    y = sub.add_parser("synth", help="write synthetic scans in the Matterport3D layout")
    y.add_argument("--out", required=True, help="new folder to create")
    y.add_argument("--scans", type=int, default=1)
    y.add_argument("--seed", type=int, default=0)
    y.add_argument("--resolution", default="320x256", help="WIDTHxHEIGHT (real data: 1280x1024)")
    y.add_argument("--realism", action="store_true", help="depth noise and holes, RGB noise, exposure changes")
    y.add_argument("--episodes", type=int, default=24, help="R2R episodes per scan")
    c = sub.add_parser("check-data", help="report missing or broken files of Matterport3D scans")
    c.add_argument("--data-root", required=True, help="the folder holding v1/scans")
    c.add_argument("--scan", action="append", default=[], help="only this scan (repeatable)")
    c.add_argument("--connectivity-dir", help="graphs (default: <data-root>/connectivity)")
    c.add_argument("--headers-only", action="store_true", help="do not decode images (faster)")
    c.add_argument("--json", action="store_true")
    nav_cli.add_parsers(sub)
    download_cli.add_parsers(sub)
    return ap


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
    report = run(engine, stages=args.stage, force=args.force, dry=args.dry,
                 keep_going=args.keep_going or config.run.keep_going,
                 jobs=args.jobs or config.run.jobs, executor=args.executor or config.run.executor,
                 address=args.address or config.run.ray_address,
                 progress=not (args.quiet or args.json))
    if args.json:
        _print_json(report.as_dict())
    else:
        _render_run(report, engine)
    return 0 if report.ok else 1


def _render_run(report: RunReport, engine: Engine) -> None:
    verb = "would run" if report.dry else "ran"
    print(f"{'stage':<18} {'parts':>6} {verb:>9} {'cached':>7} {'failed':>7} {'skipped':>8}")
    for s in report.stages:
        print(f"{s.stage:<18} {s.partitions:>6} {s.ran:>9} {s.cached:>7} {s.failed:>7} {s.skipped:>8}"
              + (f"  ({s.note})" if s.note else ""))
    for unit, cause in report.failures:
        print(f"FAILED  {unit}: {cause}")
    for unit, cause in report.skipped[:20]:
        print(f"SKIPPED {unit}: {cause}")
    if len(report.skipped) > 20:
        print(f"SKIPPED ... and {len(report.skipped) - 20} more")
    if report.dry:
        return
    state = "OK" if report.ok else f"{len(report.failures)} failed, {len(report.skipped)} skipped"
    print(f"\n{state}. Store: {engine.store_root}   manifests: {engine.manifests_root}"
          f" ({len(report.manifests_changed)} changed)")
    print("Look at: `pipeline status`, `pipeline inspect` (every artifact)")
    if report.stages:
        last = engine.pipeline.stage(report.stages[-1].stage)
        parts = engine.partitions(last)
        if parts:
            print(f"         `pipeline inspect '{last.name}@{parts[0].id}'` (one unit: stats, provenance)")
        if last.views:
            kinds = " ".join(f"--{k} {last.name}.{k}" for k in last.views)
            print(f"         `pipeline inspect {last.name} {kinds}` (pictures / exports of its first unit)")
    preview = engine.root / "preview"
    if preview.is_dir():
        print(f"Pictures: {preview}/*.png (floor plans, viewpoints, navigation graph, an episode)")


def cmd_status(args: argparse.Namespace) -> int:
    engine = _engine(args)
    rows = status(engine, stages=args.stage)
    if args.json:
        _print_json({"stages": [r.as_dict(detail=args.detail) for r in rows],
                     "problems": [{"scan": s, "viewpoint": v, "cause": c} for s, v, c in engine.problems]})
    else:
        print(f"{'stage':<18} {'scan':<16} {'state':<8} {'fresh':>6} {'stale':>6} {'missing':>8}  cause")
        for r in rows:
            causes = "; ".join(f"{c} (x{n})" for c, n in r.causes.most_common(3))
            print(f"{r.stage:<18} {r.scan:<16} {r.state:<8} {r.fresh:>6} {r.stale:>6} {r.missing:>8}  {causes}")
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
    engine = _engine(args)
    rows = [{"stage": s.name, "version": s.version, "per": s.per, "doc": s.doc,
             "inputs": {k: v.ref for k, v in s.inputs.items()}, "sources": sorted(s.sources),
             "outputs": {k: v.describe() for k, v in s.outputs.items()}}
            for s in engine.pipeline.order]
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
    detail = (insp.object_detail(engine, args.target) if args.target.startswith("sha256:")
              else insp.unit_detail(engine, args.target))
    if args.json:
        _print_json(detail)
    else:
        sys.stdout.write(orjson.dumps(detail, option=orjson.OPT_INDENT_2).decode() + "\n")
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
    realism = {"depth_noise": 0.005, "depth_holes": 0.02, "rgb_noise": 4.0, "lighting": 0.1} if args.realism else {}
    p = SynthParams(scans=args.scans, seed=args.seed, width=w, height=h, episodes_per_scan=args.episodes, **realism)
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
    from vln3d.data.connectivity import list_scans

    root = Path(args.data_root)
    conn = Path(args.connectivity_dir) if args.connectivity_dir else root / "connectivity"
    scans = args.scan or [s for s in list_scans(conn) if (root / "v1" / "scans" / s).is_dir()]
    if not scans:
        raise Vln3dError(f"no scans under {root / 'v1' / 'scans'} have a graph in {conn}")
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
    from vln3d.models.features import FeatureStore, export_hdf5, export_rgb_tsv

    engine = _engine(args)
    if args.what in ("trajectories", "navigator"):
        return _export_navigator(engine, args)
    if args.what == "rgb":
        rgb = FeatureStore(engine.store_root, engine.manifests_root, stage="rgb_features")
        if not rgb.scans:
            raise Vln3dError(f"no rgb_features in the manifests under {engine.manifests_root}: "
                             "run --stage rgb_features")
        n = export_rgb_tsv(rgb, args.out)
        print(f"wrote {n} viewpoints ({len(rgb.scans)} scans) to {args.out} (R2R feature TSV)")
        return 0
    try:
        import h5py  # noqa: F401
    except ImportError:
        raise Vln3dError("exporting HDF5 needs h5py: pip install 'vln3d[hdf5]'") from None
    store = FeatureStore(engine.store_root, engine.manifests_root)
    if not store.scans:
        raise Vln3dError(f"no encoded scans in the manifests under {engine.manifests_root}: run --stage encode")
    n = export_hdf5(store, args.out)
    print(f"wrote {n} viewpoints ({len(store.scans)} scans) to {args.out}: one dataset per '<scan>_<viewpoint>', "
          "float16 (16, 2048)")
    return 0


def _export_navigator(engine: Engine, args: argparse.Namespace) -> int:
    from vln3d.store.artifacts import load_artifact

    _, rec = insp.unit_record(engine, "train_navigator@*")
    if args.what == "navigator":
        args.out.write_bytes(Path(load_artifact(engine.objects, rec["outputs"]["weights"])).read_bytes())
        print(f"wrote the navigator's weights to {args.out} (use: --set train_navigator.init_weights={args.out})")
        return 0
    trajs = load_artifact(engine.objects, rec["outputs"]["trajectories"])
    if args.split not in trajs:
        if args.split is None:
            raise Vln3dError(f"export trajectories needs --split (one of {sorted(trajs)})")
        raise Vln3dError(f"--split {args.split!r}: the navigator was evaluated on {sorted(trajs)}")
    args.out.write_bytes(orjson.dumps(trajs[args.split]))
    print(f"wrote {len(trajs[args.split])} trajectories ({args.split}) to {args.out}; score them with "
          f"pipeline evaluate --split {args.split} --trajectories {args.out}")
    return 0


def cmd_init_backbone(args: argparse.Namespace) -> int:
    import torch
    from safetensors.torch import save_file

    from vln3d.models.resnet import ResNet

    torch.manual_seed(args.seed)
    try:
        model = ResNet(args.name)
    except ValueError as e:
        raise Vln3dError(f"--name: {e}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp))
    tmp.replace(args.out)
    print(f"wrote a randomly initialised {args.name} (seed {args.seed}, {model.dim}-d features) to {args.out}")
    return 0


COMMANDS = {"init-backbone": cmd_init_backbone,
            "export": cmd_export, "run": cmd_run, "status": cmd_status, "dag": cmd_dag, "inspect": cmd_inspect,
            "verify": cmd_verify, "gc": cmd_gc, "synth": cmd_synth, "check-data": cmd_check_data, **nav_cli.COMMANDS,
            **download_cli.COMMANDS}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `pipeline` console script."""
    args = build_parser().parse_args(argv)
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
