"""``pipeline download r2r --out DIR [--check]``: the public R2R files and graphs, checksummed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vln3d.cli.args import command
from vln3d.errors import Vln3dError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    d = command(sub, "download", "fetch the public R2R annotations and connectivity graphs (checksummed)", cmd_download)
    d.add_argument("what", choices=["r2r"], help="r2r: R2R_{train,val_seen,val_unseen,test}.json + the 90 graphs")
    d.add_argument("--out", type=Path, required=True, help="folder to fill: <out>/r2r/, <out>/connectivity/")
    d.add_argument("--check", action="store_true", help="only check the files already there (no network)")
    d.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help="no progress lines")


def cmd_download(args: argparse.Namespace) -> int:
    from vln3d.data.download import by_hand, check, download, pinned_files

    files = pinned_files()
    if args.check:
        bad = check(args.out, files)
        for path, why in bad:
            print(f"{args.out / path}: {why}", file=sys.stderr)
        if bad:
            raise Vln3dError(f"{len(bad)} of {len(files)} files under {args.out} are missing or differ "
                             f"(above); 'pipeline download r2r --out {args.out}' fetches them")
        print(f"{args.out}: all {len(files)} files present with their pinned sha256")
        return 0
    rep = download(args.out, files)
    print(f"download: {len(rep.fetched)} fetched, {len(rep.kept)} already there, {len(rep.failed)} failed")
    if rep.failed:
        for path, why in rep.failed[:5]:
            print(f"  {path}: {why}", file=sys.stderr)
        if len(rep.failed) > 5:
            print(f"  ... and {len(rep.failed) - 5} more", file=sys.stderr)
        print(by_hand(args.out, rep.failed, files), file=sys.stderr)
        raise Vln3dError(f"{len(rep.failed)} files could not be fetched (above): nothing wrong was kept")
    print(f"R2R in {args.out}: pipeline run --config configs/r2r-blind.yaml --set dataset.r2r_dir={args.out}/r2r "
          f"--set dataset.connectivity_dir={args.out}/connectivity")
    return 0

