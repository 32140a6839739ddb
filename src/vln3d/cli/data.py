"""`pipeline synth`, `check-data` and `init-backbone`: the inputs a run needs, made or checked."""

from __future__ import annotations

import argparse
from pathlib import Path

from vln3d.cli.args import command, json_flag, plural, quiet_flag
from vln3d.cli.common import print_json
from vln3d.errors import Vln3dError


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
    print(f"wrote {plural(len(scans), 'scan')}, {plural(n_vp, 'viewpoint')}, "
          f"{plural(sum(len(s.episodes) for s in scans), 'episode')} to "
          f"{args.out}\nrun them: pipeline run --data-root {args.out}\npictures: {args.out}/preview/*.png")
    return 0


def cmd_check_data(args: argparse.Namespace) -> int:
    from vln3d.data.check import check_scan
    from vln3d.data.connectivity import misnamed_graphs, scans_on_disk
    from vln3d.data.scan_files import scan_file_problems

    root = Path(args.data_root)
    conn = Path(args.connectivity_dir) if args.connectivity_dir else root / "connectivity"
    scans = args.scan or scans_on_disk(root, conn)
    if not scans:
        raise Vln3dError(f"no scans under {root / 'v1' / 'scans'} have a graph in {conn}{misnamed_graphs(conn)}")
    reports = [check_scan(root, s, conn, decode=not args.headers_only, progress=not args.json) for s in scans]
    files = {r.scan: [] if r.graph else scan_file_problems(root, r.scan, [v.viewpoint for v in r.viewpoints],
                                                           read_mesh=not args.headers_only) for r in reports}
    if args.json:
        print_json([{"scan": r.scan, "ok": r.ok and not files[r.scan], "conf": r.conf, "graph": r.graph,
                      "viewpoints": len(r.viewpoints),
                      "problems": files[r.scan] + [m for v in r.viewpoints for m in v.messages()]}
                     for r in reports])
    else:
        for r in reports:
            bad = [v for v in r.viewpoints if not v.ok]
            ok = r.ok and not files[r.scan]
            print(f"{r.scan}: {'OK' if ok else 'PROBLEMS'}  {len(r.viewpoints) - len(bad)}/{len(r.viewpoints)} "
                  "viewpoints complete")
            for line in [r.graph, r.conf, *files[r.scan], *(m for v in bad for m in v.messages())]:
                if line:
                    print(f"    {line}")
    return 0 if all(r.ok and not files[r.scan] for r in reports) else 1


def cmd_init_backbone(args: argparse.Namespace) -> int:
    from vln3d.models.resnet import write_random_checkpoint

    try:
        dim = write_random_checkpoint(args.name, args.seed, args.out)
    except ValueError as e:
        raise Vln3dError(f"--name: {e}") from None
    print(f"wrote a randomly initialised {args.name} (seed {args.seed}, {dim}-d features) to {args.out}")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    b = command(sub, "init-backbone", "write a randomly initialised ResNet checkpoint (tests, smoke runs; real runs "
                             "use torchvision's ImageNet checkpoint)", cmd_init_backbone)
    b.add_argument("--name", default="resnet18", help="resnet18 / 34 / 50 / 101 / 152")
    b.add_argument("--seed", type=int, default=0, help="torch seed of the initialisation (default 0)")
    b.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    y = command(sub, "synth", "write synthetic scans in the Matterport3D layout (RGB-D, cameras, graphs, R2R)",
                    cmd_synth)
    y.add_argument("--out", required=True, help="new folder to create")
    y.add_argument("--scans", type=int, default=1, help="how many scans (default 1)")
    y.add_argument("--seed", type=int, default=0, help="seed of the houses, viewpoints and episodes (default 0)")
    y.add_argument("--resolution", default="320x256", help="WIDTHxHEIGHT (real data: 1280x1024)")
    y.add_argument("--realism", action="store_true", help="depth noise and holes, RGB noise, exposure changes")
    y.add_argument("--episodes", type=int, default=24, help="R2R episodes per scan")
    quiet_flag(y)
    c = command(sub, "check-data", "report missing or broken files of Matterport3D scans", cmd_check_data)
    c.add_argument("--data-root", required=True, help="the folder holding v1/scans")
    c.add_argument("--scan", action="append", default=[], help="only this scan (repeatable)")
    c.add_argument("--connectivity-dir", help="graphs (default: <data-root>/connectivity)")
    c.add_argument("--headers-only", action="store_true", help="do not decode images (faster)")
    quiet_flag(c)
    json_flag(c, "the report")
