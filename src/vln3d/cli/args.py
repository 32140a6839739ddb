"""The `pipeline` command line: every subcommand and flag, with its help.

The store options (``--config``, ``--store``, ``--manifests``, ``--data-root``, ``--pipeline``,
``--set``) and ``--quiet`` may come before the subcommand (``pipeline --store S status``) or after
it; given in both places, the subcommand's value wins and ``--set`` lists add up.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

import vln3d
from vln3d.cli import download, nav

DESCRIPTION = ("vln3d: Matterport3D viewpoints -> segmentation -> semantic voxels -> 3D features -> a trained, "
               "evaluated VLN navigator, each step cached per viewpoint in a content-addressed store.")
EPILOG = ("Start with `pipeline run` (the embedded demo), then `pipeline status` and `pipeline inspect`. "
          "Exit codes: 0 fine; 1 the command found a problem (failed units, not fresh under --strict, corrupt "
          "objects); 2 bad usage, config or input.")


def _store_options(p: argparse.ArgumentParser, top: bool) -> None:
    """The options that say which config, store and data a command works on. At the top level they
    are defaults; after a subcommand they are only set when given (SUPPRESS), so they override."""
    d = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("--config", help="YAML/TOML config (default: built-in defaults)", **d)
    p.add_argument("--store", help="artifact store (default: $VLN3D_STORE, else ./store)", **d)
    p.add_argument("--manifests", help="lock-file folder (default: ./manifests)", **d)
    p.add_argument("--data-root", help="dataset root (Matterport3D layout; default: the synthetic demo)", **d)
    p.add_argument("--pipeline", help="pipeline as module:attr (default: the vln3d stages); imports that code", **d)
    p.add_argument("--set", action="append", dest="set_top" if top else "set", metavar="SECTION.KEY=VALUE",
                   default=[] if top else argparse.SUPPRESS,
                   help="override one config value, e.g. dataset.synthetic.scans=2 (repeatable)")
    p.add_argument("--quiet", "-q", action="store_true", dest="quiet_top" if top else "quiet",
                   default=False if top else argparse.SUPPRESS, help="no progress lines (in workers and training too)")


def quiet_flag(p: argparse.ArgumentParser) -> None:
    """``--quiet`` after a subcommand that takes no store options (synth, check-data, download)."""
    p.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS,
                   help="no progress lines")


def _common(p: argparse.ArgumentParser, partitions: bool = True) -> None:
    _store_options(p, top=False)
    if partitions:
        p.add_argument("--scan", action="append", default=[], help="restrict to a scan (repeatable)")
        p.add_argument("--viewpoint", action="append", default=[],
                       help="restrict per-viewpoint stages to a viewpoint (repeatable)")


def _remote(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--remote", nargs="?", const="", metavar="URL",
                   help=f"a remote cache (a folder, s3://bucket/prefix, ...; alone: the config's remote.url): {what}. "
                        "Credentials only in the environment or ~/.aws, never in the URL")


def _json(p: argparse.ArgumentParser, what: str = "the result") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON (for scripts)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pipeline", description=DESCRIPTION, epilog=EPILOG)
    ap.add_argument("--version", action="version", version=f"vln3d {vln3d.__version__}")
    _store_options(ap, top=True)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text)

    r = add("run", "bring stages up to date: compute what is not fresh, reuse what is, write manifests")
    _common(r)
    r.add_argument("--stage", action="append", default=[], help="run S and what it needs (repeatable)")
    r.add_argument("--jobs", "-j", type=int, help="worker processes (default 1)")
    r.add_argument("--executor", choices=["local", "ray"], help="scheduler (default local; ray: partitions as "
                                                                "Ray tasks; the store shared, or a --remote)")
    r.add_argument("--address", help="--executor ray: a running cluster's address (default: start a local one "
                                     "with --jobs CPUs)")
    r.add_argument("--keep-going", action="store_true", help="continue past failed partitions")
    r.add_argument("--keep", action="append", metavar="STAGE", help="store a transient stage's outputs "
                   "(project's point clouds; default: recorded, handed on, not stored; repeatable)")
    _remote(r, "read through it: a unit whose key it holds is fetched, not computed")
    r.add_argument("--push", action="store_true", help="send what this run computed to the remote")
    r.add_argument("--force", action="store_true", help="recompute the --stage stages (or all)")
    r.add_argument("--dry", action="store_true", help="show what would run, run nothing")
    _json(r, "the report")
    s = add("status", "FRESH / STALE (with the cause) / MISSING per stage and scan")
    _common(s)
    s.add_argument("--stage", action="append", default=[], help="only stage S (repeatable)")
    _json(s, "the rows")
    s.add_argument("--strict", action="store_true", help="exit 1 unless everything is FRESH")
    _remote(s, "add a column of what it holds (units it could give this store)")
    s.add_argument("--detail", action="store_true", help="one line per unit that is not FRESH")
    for name, text in (("push", "send the fresh units of the --stage stages and what they need to the remote cache"),
                       ("pull", "fetch the --stage stages' units from the remote cache (and the records of what "
                                "they need: not their objects)")):
        x = add(name, text)
        _common(x)
        x.add_argument("--stage", action="append", default=[], help="only S and what it needs (repeatable)")
        _remote(x, "the remote cache")
        _json(x, "the report")
    d = add("dag", "the stages, their inputs and outputs, in order")
    _common(d, partitions=False)
    _json(d, "the stages")
    i = add("inspect", "what is stored: every stage, one stage's units, or one unit or object in detail")
    _common(i, partitions=False)
    i.add_argument("target", nargs="?", help="a stage (its units), stage@scan (that scan's units), "
                   "stage@scan/viewpoint or stage@* (one unit), or sha256:... (an object or run record)")
    _json(i, "everything (a JSON output's full content included)")
    i.add_argument("--png", type=Path, help="write the unit's picture (e.g. voxelize: bird's-eye + 3D view)")
    i.add_argument("--ply", type=Path, help="export the unit's points (project) or voxel centres (voxelize)")
    v = add("verify", "re-hash every object, check records and manifests; exit 1 on damage (set aside)")
    _common(v, partitions=False)
    _json(v, "the report")
    g = add("gc", "remove objects no run record or manifest references (never during a run)")
    _common(g, partitions=False)
    g.add_argument("--dry", action="store_true", help="list what would be removed, remove nothing")
    g.add_argument("--wait", action="store_true", help="wait for running `pipeline run`s to end (default: refuse)")
    _json(g, "the report")
    e = add("export", "write artifacts in formats other codebases read")
    _common(e, partitions=False)
    e.add_argument("what", choices=["features", "trajectories", "navigator", "rgb"],
                   help="features: F_sem of every encoded viewpoint (HDF5); trajectories: the trained "
                        "navigator's greedy trajectories of one split (leaderboard JSON); navigator: its "
                        "weights (safetensors, for train_navigator.init_weights); rgb: the rgb_features "
                        "(36 views per viewpoint) as an R2R feature TSV or HDF5")
    e.add_argument("--format", choices=["hdf5", "json", "tsv", "safetensors"],
                   help="features: hdf5; rgb: tsv (default) or hdf5; trajectories: json; navigator: safetensors")
    e.add_argument("--split", help="trajectories only: the evaluation split (e.g. val_unseen)")
    e.add_argument("--out", required=True, type=Path, help="the file to write (replaced atomically)")
    b = add("init-backbone", "write a randomly initialised ResNet checkpoint (tests, smoke runs; real runs "
                             "use torchvision's ImageNet checkpoint)")
    b.add_argument("--name", default="resnet18", help="resnet18 / 34 / 50 / 101 / 152")
    b.add_argument("--seed", type=int, default=0, help="torch seed of the initialisation (default 0)")
    b.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    y = add("synth", "write synthetic scans in the Matterport3D layout (RGB-D, cameras, graphs, R2R)")
    y.add_argument("--out", required=True, help="new folder to create")
    y.add_argument("--scans", type=int, default=1, help="how many scans (default 1)")
    y.add_argument("--seed", type=int, default=0, help="seed of the houses, viewpoints and episodes (default 0)")
    y.add_argument("--resolution", default="320x256", help="WIDTHxHEIGHT (real data: 1280x1024)")
    y.add_argument("--realism", action="store_true", help="depth noise and holes, RGB noise, exposure changes")
    y.add_argument("--episodes", type=int, default=24, help="R2R episodes per scan")
    quiet_flag(y)
    c = add("check-data", "report missing or broken files of Matterport3D scans")
    c.add_argument("--data-root", required=True, help="the folder holding v1/scans")
    c.add_argument("--scan", action="append", default=[], help="only this scan (repeatable)")
    c.add_argument("--connectivity-dir", help="graphs (default: <data-root>/connectivity)")
    c.add_argument("--headers-only", action="store_true", help="do not decode images (faster)")
    quiet_flag(c)
    _json(c, "the report")
    nav.add_parsers(sub)
    download.add_parsers(sub)
    return ap


def merge_top_level(args: argparse.Namespace) -> argparse.Namespace:
    """Add up ``--set`` given before and after the subcommand; ``--quiet`` in either place counts.
    (The other store options need nothing: after a subcommand they are only set when given.)"""
    args.set = [*args.set_top, *getattr(args, "set", [])]
    args.quiet = args.quiet_top or getattr(args, "quiet", False)
    return args


def command_flags(args: argparse.Namespace) -> str:
    """The flags that chose this command's config, store and data, to repeat in a hint."""
    out = []
    for flag in ("config", "pipeline", "store", "manifests", "data_root"):
        value = getattr(args, flag, None)
        if value:
            out += [f"--{flag.replace('_', '-')}", str(value)]
    for item in getattr(args, "set", []):
        out += ["--set", item]
    return "".join(" " + shlex.quote(x) for x in out)
