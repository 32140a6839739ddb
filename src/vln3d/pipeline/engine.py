"""An Engine binds a pipeline to a store, a manifests folder, a data root and typed params."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vln3d.config import Config, RemoteOptions, RunOptions, build, plain
from vln3d.errors import ConfigError, DataError, Vln3dError
from vln3d.ids import IdError
from vln3d.pipeline.code import CodeDigests
from vln3d.pipeline.dag import Partitions, Pipeline, load_pipeline
from vln3d.pipeline.keys import UnhashableError, keyed_params, params_digest
from vln3d.pipeline.portability import Portability, portability
from vln3d.pipeline.stage import Partition, Stage, check_id
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.sources import SourceHashCache

if TYPE_CHECKING:
    from vln3d.store.remote_cache import RemoteCache


class DatasetNotBuilt(Vln3dError):
    """A read-only command on a store whose dataset the first run has not built yet."""


@dataclass
class Engine:
    """Everything a run, a status query or an inspection needs, resolved once."""

    pipeline: Pipeline
    store_root: Path
    manifests_root: Path
    data_root: Path | None
    params: Mapping[str, Any]
    dataset_params: Any
    scans: Sequence[str] = ()
    viewpoints: Sequence[str] = ()
    run_options: RunOptions = field(default_factory=RunOptions)
    # read-only commands: never build the dataset (a synthetic one is made by the first run)
    read_only: bool = False
    # stages whose transient outputs this run publishes (None: the config's ``run.keep``)
    keep: Sequence[str] | None = None
    # a remote cache (``remote.url`` / ``--remote``): read through, pushed to, pulled from
    remote_options: RemoteOptions = field(default_factory=RemoteOptions)
    objects: ObjectStore = field(init=False)
    records: RecordStore = field(init=False)
    code: CodeDigests = field(init=False)  # this engine's code digests (cached in the store)

    def __post_init__(self) -> None:
        self.store_root = Path(self.store_root)
        self.manifests_root = Path(self.manifests_root)
        for what, path in (("store (--store, $VLN3D_STORE)", self.store_root),
                           ("manifests folder (--manifests, run.manifests)", self.manifests_root)):
            if path.exists() and not path.is_dir():
                raise ConfigError(f"the {what} {path} is a file, not a folder")
        self.data_root = Path(self.data_root) if self.data_root else None
        self.records = RecordStore(self.store_root)
        if self.remote_options.url:  # the local store, then the remote behind it (connects on first use)
            from vln3d.store.remote_cache import RemoteCache
            from vln3d.store.tiered import TieredObjects

            self.objects = TieredObjects(self.store_root, RemoteCache.at(
                self.remote_options.url, self.remote_options.endpoint_url, self.remote_options.region,
                self.remote_options.jobs, require_signed=self.remote_options.require_signed))
        else:
            self.objects = ObjectStore(self.store_root)
        self.code = CodeDigests(self.code_cache)  # what an earlier run learned of the code (status need not parse it)
        for name, p in self.params.items():
            try:
                keyed_params(p, f"params of stage {name!r}")
            except UnhashableError as e:
                raise ConfigError(str(e)) from None
        if not 0.0 <= self.remote_options.check <= 1.0:
            raise ConfigError(f"remote.check {self.remote_options.check!r}: give the share of units taken from the "
                              "remote to recompute before trusting them, 0 to 1")
        for name in self.kept:
            stage = self.pipeline.by_name.get(name)
            if stage is None or not stage.transient:
                transient = [s.name for s in self.pipeline.stages if s.transient]
                raise ConfigError(f"run.keep: {name!r} is not a transient stage (transient: "
                                  f"{', '.join(transient) or 'none'}; every other stage's outputs are always kept)")
        problems = [msg for check in self.pipeline.checks for msg in check(self.params)]
        if problems:
            raise ConfigError("inconsistent config: " + "; ".join(problems))

    @classmethod
    def from_config(cls, config: Config, *, pipeline: Pipeline | None = None, store: str | None = None,
                    manifests: str | None = None, data_root: str | None = None,
                    scans: Sequence[str] = (), viewpoints: Sequence[str] = (), read_only: bool = False,
                    remote: str | None = None, ignore: Collection[str] = ()) -> Engine:
        """Resolve a config (plus CLI overrides) into an engine; unknown sections are errors, but
        for ``ignore``: sections another command reads (the caller names them; the engine knows none)."""
        where = Path(config.source.split(" + ")[0])  # a pipeline file a config names is found next to it
        pipe = pipeline or load_pipeline(config.run.pipeline, where.parent if where.is_file() else None)
        known = {"dataset", *pipe.by_name}
        for section in config.sections:
            if section in ignore:
                continue
            if section not in known:
                raise ConfigError(
                    f"{config.source}: unknown section {section!r} "
                    f"(sections: run, {', '.join(sorted(known))})"
                )
        params: dict[str, Any] = {}
        for s in pipe.order:  # in DAG order: a derived value comes from a stage built before it
            section = _with_derived(pipe, s.name, config.sections.get(s.name, {}), params)
            params[s.name] = build(s.params, section, f"{config.source}: {s.name}")
        params = {s.name: params[s.name] for s in pipe.stages}
        dataset_params = build(pipe.dataset.params, config.sections.get("dataset", {}),
                               f"{config.source}: dataset")
        store_root = Path(store or config.run.store or os.environ.get("VLN3D_STORE", "") or "store")
        return cls(
            pipeline=pipe, store_root=store_root,
            manifests_root=Path(manifests or config.run.manifests),
            data_root=data_root or config.run.data_root or None,
            params=params, dataset_params=dataset_params,
            scans=tuple(scans), viewpoints=tuple(viewpoints), run_options=config.run, read_only=read_only,
            remote_options=replace(config.remote, url=remote) if remote else config.remote,
        )

    def notes(self) -> list[str]:
        """What every run's summary says of this engine's settings (``Pipeline.notes``)."""
        return [line for fn in self.pipeline.notes for line in fn(self.params, self.dataset_params, self.data_root)]

    @property
    def remote(self) -> RemoteCache | None:
        """The remote cache behind this engine's store, or None."""
        return getattr(self.objects, "remote", None)

    @property
    def kept(self) -> tuple[str, ...]:
        """The transient stages whose outputs this run publishes (``--keep``, else ``run.keep``)."""
        return tuple(self.run_options.keep if self.keep is None else self.keep)

    def transient_outputs(self, stage: Stage) -> tuple[str, ...]:
        """The outputs of ``stage`` a run records but does not publish."""
        return () if stage.name in self.kept else tuple(stage.transient)

    @cached_property
    def root(self) -> Path:
        """The data root stages read: --data-root, or what the dataset's ``prepare`` made."""
        ds = self.pipeline.dataset
        if self.read_only and ds.prepare is not None and ds.locate is not None:
            found = ds.locate(self.dataset_params, self.data_root, self.store_root)
            if found is None:
                raise DatasetNotBuilt(f"nothing has been computed in {self.store_root}: its dataset is not built "
                                      "yet (the first `pipeline run` builds it)")
            return Path(found)
        if ds.prepare is not None:
            return Path(ds.prepare(self.dataset_params, self.data_root, self.store_root))
        return self.data_root or Path(".")

    @property
    def problems(self) -> list[tuple[str, str, str]]:
        """Dataset entries rejected while listing partitions: (scan, raw id, reason)."""
        return self._listing[1]

    @property
    def universe(self) -> dict[str, tuple[str, ...]]:
        """scan -> its viewpoints, after the --scan filter (never after --viewpoint)."""
        return self._listing[0]

    @cached_property
    def _listing(self) -> tuple[dict[str, tuple[str, ...]], list[tuple[str, str, str]]]:
        """The dataset listed once: (scan -> viewpoints, rejected entries)."""
        raw = self.pipeline.dataset.fn(self.dataset_params, self.root)
        problems: list[tuple[str, str, str]] = []
        if isinstance(raw, Partitions):
            raw, problems = raw.scans, list(raw.problems)
        out: dict[str, tuple[str, ...]] = {}
        for scan, vps in raw.items():
            try:
                check_id("scan", scan)
                for vp in vps:
                    check_id("viewpoint", vp)
            except IdError as e:
                raise DataError(f"the dataset under {self.root}: {e} (scan {scan!r})") from None
            out[scan] = tuple(vps)
        if self.scans:
            unknown = [s for s in self.scans if s not in out]
            if unknown:
                raise Vln3dError(f"unknown scan(s) {unknown}; the dataset has {len(out)} scans")
            out = {s: out[s] for s in self.scans}
            problems = [pr for pr in problems if pr[0] in out]
        if self.viewpoints:
            known = {vp for vps in out.values() for vp in vps}
            unknown = [v for v in self.viewpoints if v not in known]
            if unknown:
                raise Vln3dError(f"unknown viewpoint(s) {unknown} in the selected scans")
        return out, problems

    def partitions(self, stage: Stage) -> list[Partition]:
        """The partitions of ``stage`` selected by --scan / --viewpoint."""
        if stage.per == "viewpoint":
            want = set(self.viewpoints)
            return [Partition(s, v) for s, vps in self.universe.items() for v in vps
                    if not want or v in want]
        if self.viewpoints:
            return []  # coarser stages need whole scans; --viewpoint selects part of one
        if stage.per == "scan":
            return [Partition(s) for s in self.universe]
        return [Partition()]

    def children(self, consumer: Partition, producer: Stage) -> list[Partition]:
        """The finer partitions of ``producer`` that one coarser partition consumes."""
        scans = [consumer.scan] if consumer.scan is not None else list(self.universe)
        if producer.per == "viewpoint":
            return [Partition(s, v) for s in scans for v in self.universe[s]]
        return [Partition(s) for s in scans]

    @cached_property
    def portability(self) -> dict[str, Portability]:
        """Per stage: are its outputs, its key, each input the same bits on every CPU?"""
        return portability(list(self.pipeline.order), dict(self.params))

    @cached_property
    def params_digests(self) -> dict[str, str]:
        return {n: params_digest(p, f"params of stage {n!r}") for n, p in self.params.items()}

    @property
    def code_cache(self) -> Path:
        """Where `pipeline run` keeps what parsing the stages' code found (vln3d.pipeline.code): in
        this user's own cache folder, never in the store, so another user of a shared store cannot
        make this one's `status` call changed code unchanged (a hint only: runs record the digest
        of the code they import, whatever the cache says)."""
        return user_cache_dir() / "code.json"

    def source_cache(self) -> SourceHashCache:
        return SourceHashCache(self.store_root / "cache" / "sources.sqlite")


def user_cache_dir() -> Path:
    """This user's cache folder for vln3d (``$VLN3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/vln3d``, else
    ``~/.cache/vln3d``), made private to them (0700) when it is made."""
    env = os.environ.get("VLN3D_CACHE_DIR")
    root = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vln3d"
    if not root.is_dir():
        with contextlib.suppress(OSError):  # a read-only home: the cache is optional
            root.mkdir(parents=True, mode=0o700)
    return root


def _with_derived(pipe: Pipeline, stage: str, section: Mapping[str, Any], built: Mapping[str, Any]) -> dict[str, Any]:
    """``section`` with each of the pipeline's derived keys for ``stage`` that it leaves out filled in."""
    out = dict(section)
    for dotted, fn in pipe.derived.items():
        head, *path = dotted.split(".")
        if head != stage or not path:
            continue
        node = out
        for part in path[:-1]:
            child = node.get(part)
            if child is not None and not isinstance(child, Mapping):
                break  # a scalar where a section belongs: build() names the key
            node[part] = node = dict(child or {})
        else:
            if path[-1] not in node:
                try:
                    value = fn(built)
                except Vln3dError as e:
                    raise ConfigError(f"{dotted} (derived): {e}") from None
                node[path[-1]] = plain(value)
    return out
