"""`pipeline verify` and `gc`: the store's integrity and its garbage."""

from __future__ import annotations

import argparse

from vln3d.cli.args import command, common, json_flag
from vln3d.cli.common import engine_of, print_json
from vln3d.errors import Vln3dError
from vln3d.store.maintenance import gc, verify


def cmd_verify(args: argparse.Namespace) -> int:
    engine = engine_of(args, read_only=True)
    if not engine.store_root.is_dir():
        raise Vln3dError(f"store {engine.store_root} does not exist (--store, $VLN3D_STORE): nothing to verify")
    rep = verify(engine.store_root, engine.manifests_root, engine.remote)
    if args.json:
        print_json(rep.as_dict())
    else:
        print(f"{rep.objects} objects, {rep.records} run records checked")
        for c in rep.corrupt:
            print(f"CORRUPT {c}")
        for m in rep.missing:
            print(f"MISSING {m}")
        if rep.on_remote:
            print(f"note: {rep.on_remote} objects the records name are on the remote cache, not here "
                  "(`pipeline pull` fetches them)")
        if rep.absent_records:
            print(f"note: {len(rep.absent_records)} manifest entries have no run record in this store")
        print("OK" if rep.ok else "FAILED")
    return 0 if rep.ok else 1


def cmd_gc(args: argparse.Namespace) -> int:
    engine = engine_of(args, read_only=True)
    rep = gc(engine.store_root, engine.manifests_root, dry=args.dry, wait=args.wait)
    if args.json:
        print_json(rep.as_dict())
    else:
        verb = "would remove" if args.dry else "removed"
        print(f"{verb} {len(rep.removed)} objects ({rep.bytes / 1e6:.2f} MB), {rep.tmp_removed} stale temp files")
        if rep.strays:
            print(f"left {len(rep.strays)} things under objects/ that are no objects (first: {rep.strays[0]}): "
                  "`pipeline verify` sets them aside")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    v = command(sub, "verify", "re-hash every object, check records and manifests; exit 1 on damage (set aside)",
                    cmd_verify)
    common(v, partitions=False)
    json_flag(v, "the report")
    g = command(sub, "gc", "remove objects no run record or manifest references (never during a run)", cmd_gc)
    common(g, partitions=False)
    g.add_argument("--dry", action="store_true", help="list what would be removed, remove nothing")
    g.add_argument("--wait", action="store_true", help="wait for running `pipeline run`s to end (default: refuse)")
    json_flag(g, "the report")
