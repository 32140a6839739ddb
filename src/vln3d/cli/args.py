"""The `pipeline` command line: every subcommand and flag, with its help.

The store options (``--config``, ``--store``, ``--manifests``, ``--data-root``, ``--pipeline``,
``--set``) and ``--quiet`` may come before the subcommand (``pipeline --store S status``) or after
it; given in both places, the subcommand's value wins and ``--set`` lists add up.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Callable, Sequence
from types import ModuleType

import vln3d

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
    verbose_flag(p, top)


def verbose_flag(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``-v`` (what the engine does, as log lines on stderr), ``-vv`` (every unit, tracebacks)."""
    p.add_argument("--verbose", "-v", action="count", dest="verbose_top" if top else "verbose",
                   default=0 if top else argparse.SUPPRESS, help="log what the engine does (-vv: more)")


def quiet_flag(p: argparse.ArgumentParser) -> None:
    """``--quiet`` after a subcommand that takes no store options (synth, check-data, download)."""
    p.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS,
                   help="no progress lines")
    verbose_flag(p)


def common(p: argparse.ArgumentParser, partitions: bool = True) -> None:
    """The store options after a subcommand, and (``partitions``) --scan / --viewpoint."""
    _store_options(p, top=False)
    if partitions:
        p.add_argument("--scan", action="append", default=[], help="restrict to a scan (repeatable)")
        p.add_argument("--viewpoint", action="append", default=[],
                       help="restrict per-viewpoint stages to a viewpoint (repeatable)")


def remote_flag(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--remote", nargs="?", const="", metavar="URL",
                   help=f"a remote cache (a folder, s3://bucket/prefix, ...; alone: the config's remote.url): {what}. "
                        "Credentials only in the environment or ~/.aws, never in the URL")


def json_flag(p: argparse.ArgumentParser, what: str = "the result") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON (for scripts)")


def command(sub: argparse._SubParsersAction, name: str, text: str,
            handler: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """Add one subcommand and the function that runs it: how every CLI module adds its commands."""
    p = sub.add_parser(name, help=text, description=text)
    p.set_defaults(handler=handler)
    return p


def build_parser(modules: Sequence[ModuleType] = ()) -> argparse.ArgumentParser:
    """The `pipeline` parser: the top-level options, then each module's commands (its
    ``add_parsers(sub)``; default: every CLI module, in the order of ``pipeline --help``)."""
    ap = argparse.ArgumentParser(prog="pipeline", description=DESCRIPTION, epilog=EPILOG)
    ap.add_argument("--version", action="version", version=f"vln3d {vln3d.__version__}")
    _store_options(ap, top=True)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    if not modules:
        from vln3d.cli import COMMAND_MODULES

        modules = COMMAND_MODULES
    for module in modules:
        module.add_parsers(sub)
    # which store options each command reads: one given before a command that does not is refused
    ap.set_defaults(accepts={name: {a.dest for a in p._actions} for name, p in sub.choices.items()})
    return ap


STORE_OPTIONS = {"config": "--config", "store": "--store", "manifests": "--manifests", "data_root": "--data-root",
                 "pipeline": "--pipeline", "set": "--set"}


def merge_top_level(args: argparse.Namespace) -> argparse.Namespace:
    """Add up ``--set`` given before and after the subcommand; ``--quiet`` in either place counts.
    (The other store options need nothing: after a subcommand they are only set when given.) A
    store option given before a command that does not read it is an error naming both: nothing
    given is silently ignored."""
    accepts = getattr(args, "accepts", {}).get(args.command)
    if accepts is not None:
        given = [flag for dest, flag in STORE_OPTIONS.items()
                 if (args.set_top if dest == "set" else getattr(args, dest, None)) and dest not in accepts]
        if given:
            from vln3d.errors import ConfigError

            raise ConfigError(f"pipeline {args.command} takes no {', '.join(given)} (given before the command): "
                              f"see `pipeline {args.command} --help` for what it reads")
    args.set = [*args.set_top, *getattr(args, "set", [])]
    args.quiet = args.quiet_top or getattr(args, "quiet", False)
    args.verbose = args.verbose_top + getattr(args, "verbose", 0)
    return args


def plural(n: int, word: str) -> str:
    """``1 scan``, ``2 scans``."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def command_flags(args: argparse.Namespace) -> str:
    """The flags that chose this command's config, store and data, to repeat in a hint."""
    out = []
    for flag in ("config", "pipeline", "store", "manifests", "data_root"):
        value = getattr(args, flag, None)
        if value:
            out += [f"--{flag.replace('_', '-')}", str(value)]
    for item in getattr(args, "set", []):
        out += ["--set", item]
    remote = getattr(args, "remote", None)
    if remote is not None:  # `--remote` alone (the config's) or with its URL
        out += ["--remote", remote] if remote else ["--remote"]
    return "".join(" " + shlex.quote(x) for x in out)
