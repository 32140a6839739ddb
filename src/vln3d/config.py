"""Typed, immutable configuration: YAML or TOML -> frozen dataclasses.

A config file has a ``run`` section (:class:`RunOptions`), a ``dataset`` section (the
pipeline's dataset Params) and one section per stage (that stage's Params). ``base: FILE``
(relative to the file's folder; never absolute, so a config means the same on every machine)
inherits another config; sections merge key by key. Unknown sections or
keys and wrong types are errors naming the file and the key.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from vln3d.errors import ConfigError

DEFAULT_PIPELINE = "vln3d.stages:default_pipeline"


@dataclass(frozen=True)
class StageResources:
    """What one task of a stage asks Ray for (``run.resources.<stage>``)."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0


@dataclass(frozen=True)
class RunOptions:
    """Where things are and how to run; CLI flags override these, these override defaults."""

    pipeline: str = DEFAULT_PIPELINE
    store: str = ""  # "" -> $VLN3D_STORE, else ./store
    manifests: str = "manifests"
    # portable: machine-dependent digests read "machine-dependent", so the lock files are the same
    # on every CPU; full: every digest, as the run records have them (vln3d.pipeline.portability)
    manifest_detail: Literal["portable", "full"] = "portable"
    data_root: str = ""
    jobs: int = 1
    executor: str = "local"  # local | ray
    keep_going: bool = False
    ray_address: str = ""  # --address: a running Ray cluster ("" = start a local one)
    ray_retries: int = 2  # Ray re-runs a task whose worker died this many times
    resources: dict[str, StageResources] = dataclasses.field(default_factory=dict)  # per stage, for Ray
    # transient stages (project) whose outputs are published anyway, for inspection and debugging
    keep: tuple[str, ...] = ()
    # a viewpoint's chain of per-viewpoint stages in one worker task, no barrier between stages;
    # false: stage by stage, a barrier after each (how runs went before issue 19; for comparison)
    chain: bool = True


@dataclass(frozen=True)
class RemoteOptions:
    """The ``remote:`` section: a cache shared by several stores (``pipeline push / pull``,
    ``run --remote``; :mod:`vln3d.store.remote`). Credentials are never part of it."""

    url: str = ""  # a folder, file:///..., s3://bucket/prefix, or another fsspec URL ("" = none)
    endpoint_url: str = ""  # an S3-compatible service (MinIO, Ceph, R2, ...); "" = $AWS_ENDPOINT_URL, else AWS
    region: str = ""  # "" = $AWS_DEFAULT_REGION, else us-east-1
    jobs: int = 8  # concurrent transfers
    # run --remote: recompute this share of the units taken from it (0..1) before trusting them
    check: float = 0.0
    # refuse records on it that are not signed with the team key ($VLN3D_TEAM_KEY; docs/remote.md)
    require_signed: bool = False


@dataclass(frozen=True)
class Config:
    """A loaded config: run options plus raw sections, typed later against the pipeline."""

    run: RunOptions
    sections: Mapping[str, Mapping[str, Any]]
    source: str = "<defaults>"
    remote: RemoteOptions = dataclasses.field(default_factory=RemoteOptions)


def _read(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    if path.resolve() in chain:
        raise ConfigError(f"{chain[-1]}: 'base' makes a cycle: "
                          + " -> ".join(str(p) for p in (*chain, path.resolve())))
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config {path} is not a UTF-8 text file (byte {e.start} is {e.object[e.start]:#04x}): "
                          "give a YAML or TOML file") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'YAML'}: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    base = data.pop("base", None)
    merged: dict[str, Any] = {}
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(f"{path}: 'base' must be a file name")
        if Path(base).is_absolute():  # a config names files it travels with; a machine's paths go on the CLI
            raise ConfigError(f"{path}: 'base' {base!r} is an absolute path; name the file relative to "
                              f"{path.parent} (or give an absolute one on the command line: --config FILE)")
        target = (path.parent / base).resolve()
        top = (chain[0] if chain else path.resolve()).parent
        if target.suffix not in (".yaml", ".yml", ".toml"):
            raise ConfigError(f"{path}: 'base' {base!r} is not a config file (.yaml, .yml or .toml)")
        if not any(target.is_relative_to(r) for r in (top.parent, Path.cwd().resolve())):
            raise ConfigError(f"{path}: 'base' {base!r} leaves the tree of the config given (its folder {top} and the "
                              "one above) and the working folder; give another file on the command line: --config FILE")
        merged = _read(path.parent / base, (*chain, path.resolve()))
    for name, section in data.items():
        if not isinstance(section, dict):
            raise ConfigError(f"{path}: section {name!r} must be a mapping, got {type(section).__name__}")
        merged[name] = deep_merge(merged.get(name, {}), section)
    return merged


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``; nested mappings merge key by key (lists and values replace)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: str | Path | None) -> Config:
    """Read a config file (or the built-in defaults when ``path`` is None)."""
    if path is None:
        return Config(run=RunOptions(), sections={})
    p = Path(path)
    raw = _read(p)
    run = build(RunOptions, raw.pop("run", {}), f"{p}: run")
    remote = build(RemoteOptions, raw.pop("remote", {}), f"{p}: remote")
    return Config(run=run, sections=raw, source=str(p), remote=remote)


def build(cls: type, values: Mapping[str, Any], where: str) -> Any:
    """Instantiate frozen dataclass ``cls`` from ``values``, checking every key and type.

    A nested section (a field whose type is a dataclass) starts from that field's default, so
    ``pretrain: {encoder: {out_xy: 2}}`` changes ``out_xy`` and keeps the encoder ``pretrain``
    defines, not the bare ``EncoderConfig()``.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(fields)})")
        base = _default(fields[key])
        if isinstance(value, dict) and dataclasses.is_dataclass(base) and type(base) is hints[key]:
            value = {**{f.name: plain(getattr(base, f.name)) for f in dataclasses.fields(base)}, **value}
        kwargs[key] = _coerce(value, hints[key], f"{where}.{key}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def plain(value: Any) -> Any:
    """A default field value as a config would write it (nested dataclasses as mappings)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return list(value) if isinstance(value, tuple) else value


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: unexpected value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: must be one of {list(args)}, got {value!r}")
        return value
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_coerce(k, kt, f"{where} key"): _coerce(v, vt, f"{where}.{k}") for k, v in value.items()}
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
        item = args[0] if args else Any
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {type(value).__name__} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads `1e300` (no dot) as text: it is a number all the same
            with contextlib.suppress(ValueError):
                value = float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {type(value).__name__} {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported field type {tp!r}")


def apply_overrides(config: Config, items: list[str]) -> Config:
    """``SECTION.KEY[.SUBKEY]=VALUE`` overrides (values parsed as YAML), e.g. from ``--set``."""
    if not items:
        return config
    sections: dict[str, Any] = {k: dict(v) for k, v in config.sections.items()}
    sections["run"] = dataclasses.asdict(config.run)  # plain data again: typed once more below
    sections["remote"] = dataclasses.asdict(config.remote)
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: write SECTION.KEY=VALUE, e.g. dataset.synthetic.scans=2")
        path, raw = item.split("=", 1)
        keys = path.split(".")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML ({e})") from None
        node = sections.setdefault(keys[0], {})
        for i, k in enumerate(keys[1:-1], start=1):
            here = node.get(k)
            if here is not None and not isinstance(here, Mapping):
                raise ConfigError(f"--set {item!r}: {'.'.join(keys[:i + 1])} is a value ({here!r}), not a section")
            node[k] = dict(here or {})
            node = node[k]
        node[keys[-1]] = value
    run, remote = sections.pop("run"), sections.pop("remote")
    return Config(build(RunOptions, run, "--set run"), sections, config.source + " + --set",
                  build(RemoteOptions, remote, "--set remote"))
