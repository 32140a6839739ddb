"""`pipeline verify` and `gc`: the store's integrity and its garbage."""

from __future__ import annotations

import argparse
import secrets
from typing import TYPE_CHECKING

from vln3d.cli.args import command, common, json_flag, remote_flag
from vln3d.cli.common import engine_of, print_json
from vln3d.errors import ConfigError, Vln3dError

if TYPE_CHECKING:  # the handlers import what they use: `pipeline --help` loads none of it
    from vln3d.pipeline.engine import Engine


def cmd_verify(args: argparse.Namespace) -> int:
    from vln3d.pipeline.recheck import Verdict, parse_amount, recheck_store
    from vln3d.store.maintenance import verify

    engine = engine_of(args, read_only=True)
    if args.remote is not None:
        return _verify_remote(engine, args)
    if args.repair:
        raise ConfigError("--repair: it mends a remote from this store; give --remote too (this store's own "
                          "damage is set aside by a plain verify, and recomputed by the next run)")
    if not engine.store_root.is_dir():
        raise Vln3dError(f"store {engine.store_root} does not exist (--store, $VLN3D_STORE): nothing to verify")
    amount = parse_amount(args.recompute, "--recompute") if args.recompute else None
    if args.stage and amount is None:
        raise ConfigError("--stage: verify checks every record; --stage chooses what --recompute recomputes")
    rep = verify(engine.store_root, engine.manifests_root, engine.remote)
    if amount is not None:
        seed = args.seed if args.seed is not None else secrets.randbelow(2**31)
        for c in recheck_store(engine, amount, args.stage, seed, rep.suspect_units):
            {Verdict.MATCH: rep.recomputed, Verdict.DIFFERS: rep.differ, Verdict.UNCHECKED: rep.unchecked}[
                c.verdict].append(c.line())
        rep.seed = seed
    if args.json:
        print_json(rep.as_dict())
    else:
        print(f"{rep.objects} objects, {rep.records} run records checked")
        for c in rep.corrupt:
            print(f"CORRUPT {c}")
        for m in rep.missing:
            print(f"MISSING {m}")
        for line in rep.bad_records:
            print(f"BAD     {line}")
        for line in rep.disagree:
            print(f"DIFFERS {line}")
        for line in rep.suspect:
            print(f"SUSPECT {line}")
        for line in rep.differ:
            print(f"WRONG   {line}: set aside, the next run recomputes it")
        for line in rep.unchecked:
            print(f"UNCHECKED {line}")
        if amount is not None:
            print(f"recomputed {len(rep.recomputed) + len(rep.differ) + len(rep.unchecked)} units (--seed {rep.seed}): "
                  f"{len(rep.recomputed)} as recorded, {len(rep.differ)} wrong, {len(rep.unchecked)} not decided")
        if rep.on_remote:
            print(f"note: {rep.on_remote} objects the records name are on the remote cache, not here "
                  "(`pipeline pull` fetches them)")
        for line in rep.absent_records[:5]:
            print(f"ABSENT  {line}: a manifest entry with no run record in this store (a plain `pipeline run` "
                  "recomputes or rewrites it)")
        if len(rep.absent_records) > 5:
            print(f"note: {len(rep.absent_records)} manifest entries in all have no run record in this store")
        print("OK" if rep.ok else "FAILED")
    return 0 if rep.ok else 1


def _verify_remote(engine: Engine, args: argparse.Namespace) -> int:
    from vln3d.pipeline.remote_maintenance import verify_remote
    from vln3d.store.objects import ObjectStore
    from vln3d.store.signing import TEAM_KEY_ENV

    remote = engine.remote
    if remote is None:
        raise ConfigError("--remote: give its URL, or set remote.url in the config")
    rep = verify_remote(remote, ObjectStore(engine.store_root), engine.records, repair=args.repair)
    if args.json:
        print_json(rep.as_dict())
        return 0 if rep.ok else 1
    print(f"remote {rep.where}: {rep.objects} objects, {rep.records} run records checked")
    for line in rep.damaged:
        print(f"DAMAGED {line}")
    for line in rep.bad_records:
        print(f"BAD     {line}")
    for line in rep.missing:
        print(f"MISSING {line}")
    for line in rep.suspect:
        print(f"SUSPECT {line}")
    for line in rep.repaired:
        print(f"REPAIRED {line}")
    for line in rep.unrepaired:
        print(f"NOT REPAIRED {line}")
    if rep.unsigned:
        print(f"note: {rep.unsigned} run records are not signed with the team key (${TEAM_KEY_ENV}); a reader that "
              "requires signatures (remote.require_signed) refuses them: push them again with the key set")
    found = rep.damaged or rep.bad_records or rep.missing or rep.suspect
    if found and not args.repair:
        print("`pipeline verify --remote --repair` sends again from this store what it holds of these")
    print("OK" if rep.ok else "FAILED")
    return 0 if rep.ok else 1


def cmd_gc(args: argparse.Namespace) -> int:
    from vln3d.store.maintenance import gc

    engine = engine_of(args, read_only=True)
    if args.remote is not None:
        return _gc_remote(engine, args)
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


def _gc_remote(engine: Engine, args: argparse.Namespace) -> int:
    from vln3d.pipeline.remote_maintenance import GRACE_S, gc_remote

    remote = engine.remote
    if remote is None:
        raise ConfigError("--remote: give its URL, or set remote.url in the config")
    if not (args.dry or args.yes):
        raise ConfigError("gc --remote deletes from a cache others share: say --dry (list) or --yes (delete)")
    rep = gc_remote(remote, dry=args.dry)
    if args.json:
        print_json(rep.as_dict())
        return 0
    verb = "would remove" if args.dry else "removed"
    print(f"remote {rep.where}: {verb} {len(rep.removed)} objects no run record names ({rep.bytes / 1e6:.2f} MB) "
          f"and {rep.partial} partial uploads; spared {rep.spared} younger than the grace period "
          f"({GRACE_S / 3600:.0f} h)")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    v = command(sub, "verify", "re-hash every object, check records and manifests; exit 1 on damage (set aside)",
                    cmd_verify)
    common(v, partitions=False)
    v.add_argument("--recompute", metavar="FRACTION|N", help="also run a sample of the units again (0.1: a tenth, "
                   "1.0: all, 5: five) and compare: a portable stage byte for byte, others within tolerance; a "
                   "record whose outputs differ is set aside and its unit recomputed by the next run")
    v.add_argument("--stage", action="append", default=[], help="--recompute: units of this stage only (repeatable)")
    v.add_argument("--seed", type=int, help="--recompute: the sample's seed (default: a new one, printed)")
    remote_flag(v, "check it instead of this store: re-hash its objects, check its records")
    v.add_argument("--repair", action="store_true", help="--remote: send again from this store what it holds of "
                   "what is damaged, missing or wrong there")
    json_flag(v, "the report")
    g = command(sub, "gc", "remove objects no run record or manifest references (never during a run)", cmd_gc)
    common(g, partitions=False)
    g.add_argument("--dry", action="store_true", help="list what would be removed, remove nothing")
    g.add_argument("--wait", action="store_true", help="wait for running `pipeline run`s to end (default: refuse)")
    remote_flag(g, "collect its garbage instead (objects no record names, partial uploads; never during a push)")
    g.add_argument("--yes", action="store_true", help="--remote: delete (default there: refuse without --dry/--yes)")
    json_flag(g, "the report")
