"""What every command shares: the config and engine its flags name, JSON output."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from vln3d.config import Config
    from vln3d.pipeline.engine import Engine


def config_of(args: argparse.Namespace) -> Config:
    """The config file, then --set overrides, then --pipeline."""
    from vln3d.config import apply_overrides, load_config

    config = apply_overrides(load_config(args.config), args.set)
    if args.pipeline:
        config = dataclasses.replace(config, run=dataclasses.replace(config.run, pipeline=args.pipeline))
    return config


# Sections a command reads (and validates) besides the pipeline's: `pipeline ablate`'s settings
# (vln3d.experiments.ablate); every other command on such a config leaves them alone.
COMMAND_SECTIONS = frozenset({"ablate"})


def engine_of(args: argparse.Namespace, config: Config | None = None, read_only: bool = False) -> Engine:
    """The engine the flags name; ``read_only`` (status, inspect, ...): it never builds a dataset."""
    from vln3d.pipeline.engine import Engine

    return Engine.from_config(config or config_of(args), store=args.store, manifests=args.manifests,
                              data_root=args.data_root, scans=getattr(args, "scan", ()),
                              viewpoints=getattr(args, "viewpoint", ()), read_only=read_only,
                              remote=getattr(args, "remote", None), ignore=COMMAND_SECTIONS)


def print_json(obj: object) -> None:
    import orjson

    sys.stdout.write(orjson.dumps(obj, option=orjson.OPT_INDENT_2).decode() + "\n")
