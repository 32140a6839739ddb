"""Stage declarations: a pure function, a frozen Params dataclass and one record.

A stage never touches the store, argv or globals. The engine calls
``fn(**inputs, **sources, p=params)`` and, when the function asks for it, ``partition=``
(a :class:`Partition`, whose ``seed(base)`` gives the per-partition seed H(base, partition)).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vln3d.errors import DagError
from vln3d.formats import OutputSpec
from vln3d.ids import check_id  # noqa: F401  (re-exported)
from vln3d.pipeline.code import CodeDigests, code_digest, legacy_code_digest

Per = Literal["viewpoint", "scan", "all"]
GRANULARITY = {"all": 0, "scan": 1, "viewpoint": 2}
# kinds whose in-memory value is what a consumer would read back (a transient output is handed on as it is)
TRANSIENT_KINDS = ("array", "compressed", "ragged")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True, order=True)
class Partition:
    """One unit of caching and scheduling: ``scan/viewpoint``, ``scan`` or ``*`` (all)."""

    scan: str | None = None
    viewpoint: str | None = None
    id: str = field(init=False, compare=False, repr=False)  # computed once: planning reads it a lot

    def __post_init__(self) -> None:
        pid = "*" if self.scan is None else self.scan if self.viewpoint is None else f"{self.scan}/{self.viewpoint}"
        object.__setattr__(self, "id", pid)

    @property
    def per(self) -> Per:
        if self.scan is None:
            return "all"
        return "scan" if self.viewpoint is None else "viewpoint"

    def seed(self, base: int) -> int:
        """Per-partition seed = H(base, partition): independent of worker order."""
        h = hashlib.sha256(f"{int(base)}:{self.id}".encode()).digest()
        return int.from_bytes(h[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF

    def __str__(self) -> str:
        return self.id


@dataclass(frozen=True)
class SourceContext:
    """What a source resolver may use to find files: the data root and the dataset params."""

    data_root: Path
    dataset: Any = None


@dataclass(frozen=True)
class Source:
    """Declared external files of one partition, hashed by content.

    ``resolve(partition, params, ctx)`` returns ``{name: path}``; names (not absolute paths)
    go into the key, so moving the data root invalidates nothing. The stage receives the
    mapping ``{name: Path}`` as its argument named after the source.
    """

    resolve: Callable[[Partition, Any, SourceContext], Mapping[str, Path]]
    doc: str = ""
    # The same files for every partition (a model, a checkpoint): resolved once before anything
    # runs, so a missing one stops a run at once, not after the stages before it have run.
    shared: bool = False


@dataclass(frozen=True)
class Input:
    """A reference to another stage's output, ``"stage.output"``, with an optional expected spec."""

    ref: str
    spec: OutputSpec | None = None

    @property
    def stage(self) -> str:
        return self.ref.split(".", 1)[0]

    @property
    def output(self) -> str:
        return self.ref.split(".", 1)[1]


@dataclass(frozen=True)
class Group:
    """Several outputs of one stage as one argument: ``Group("voxelize", ("coords", "shape"))``.

    The function receives ``{output: value}`` (from a coarser or equal stage) or, from a finer
    one, ``{partition id: {output: value}}``, loaded on access. Each member is keyed, planned and
    recorded as if wired alone under its output name (``coords``, ``shape``), so grouping inputs
    is a calling convention: it never changes a key or strands a cache.
    """

    stage: str
    outputs: tuple[str, ...]

    def members(self) -> dict[str, Input]:
        return {name: Input(f"{self.stage}.{name}") for name in self.outputs}


@dataclass(frozen=True)
class Stage:
    """A DAG node: ``fn`` mapped over partitions of granularity ``per``."""

    name: str
    fn: Callable[..., Mapping[str, Any]]
    version: str
    per: Per
    params: type
    outputs: Mapping[str, OutputSpec]
    inputs: Mapping[str, str | Input | Group] = field(default_factory=dict)
    sources: Mapping[str, Source] = field(default_factory=dict)
    # Optional pictures/exports for `pipeline inspect --png/--ply`: kind -> fn(outputs, params, path).
    views: Mapping[str, Callable[..., None]] = field(default_factory=dict)
    # Modules (besides fn's own) whose source makes up the stage's code digest, e.g. its kernels.
    code: tuple[str, ...] = ()
    # Packages whose modules count in the code digest when fn's module or a declared one imports
    # them, transitively (the project's compute floors; empty: fn's module and ``code`` only).
    # A pipeline's ``code_roots`` fill a stage that declares none.
    code_roots: tuple[str, ...] = ()
    # Long stages (training): fn gets ``workdir``, a folder kept across kills for its key, to
    # checkpoint into and resume from; removed once the unit's record is committed.
    resumable: bool = False
    # Bit-portable: the same inputs give the same output bytes on any x86-64 CPU (with the pinned
    # libraries). False for float training/inference (torch: kernels differ per instruction set),
    # which is deterministic on one machine only; a function of the params where it depends on
    # them. See vln3d.pipeline.portability.
    portable: bool | Callable[[Any], bool] = True
    # Filled from ``inputs`` (argument -> the member inputs a Group packs into it); a field, not
    # derived, so ``dataclasses.replace`` of a stage keeps its groups.
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    # Intermediate outputs (True: all of them, or a tuple of names): computed, recorded (digests,
    # so keys stay content-based) and handed to consumers in the same worker task, but not
    # published; a consumer that runs later has them recomputed, and so does `pipeline inspect`.
    # ``run.keep`` / ``--keep STAGE`` publishes them (inspection, debugging).
    transient: bool | tuple[str, ...] = False
    # Batching across partitions (a learned model on a GPU): ``batch([kwargs, ...])`` computes the
    # outputs of several units in one call (each kwargs what ``fn`` would get), and
    # ``batch_units(params)`` says how many units a call takes (1: none). A worker then runs that
    # many partitions' chains side by side; records, keys and outputs are per unit as ever.
    batch: Callable[[list[dict[str, Any]]], list[Mapping[str, Any]]] | None = None
    batch_units: Callable[[Any], int] | None = None

    def __post_init__(self) -> None:
        where = f"stage {self.name!r}"
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise DagError(f"{where}: a stage name is lower_snake_case")
        if not isinstance(self.version, str) or not self.version:
            raise DagError(f"{where}: version must be a non-empty string")
        if self.per not in GRANULARITY:
            raise DagError(f"{where}: per must be one of viewpoint, scan, all (got {self.per!r})")
        if not (dataclasses.is_dataclass(self.params) and self.params.__dataclass_params__.frozen):
            raise DagError(f"{where}: params must be a frozen dataclass")
        if not self.outputs:
            raise DagError(f"{where}: declares no outputs")
        transient = tuple(self.outputs) if self.transient is True else tuple(self.transient or ())
        unknown = [n for n in transient if n not in self.outputs]
        if unknown:
            raise DagError(f"{where}: transient names outputs it does not declare: {unknown}")
        object.__setattr__(self, "transient", transient)
        if (self.batch is None) != (self.batch_units is None):
            raise DagError(f"{where}: batch and batch_units go together")
        inputs: dict[str, Input] = {}
        groups: dict[str, tuple[str, ...]] = dict(self.groups)
        for arg, v in self.inputs.items():
            if isinstance(v, Group):  # flattened: the members are the inputs the engine keys
                clash = [m for m in v.outputs if m in inputs or m in self.inputs]
                if clash or not v.outputs:
                    raise DagError(f"{where}: group {arg!r} needs outputs whose names no other input uses "
                                   f"(clash: {clash})")
                inputs.update(v.members())
                groups[arg] = tuple(v.outputs)
                continue
            inputs[arg] = v if isinstance(v, Input) else Input(v)
            if inputs[arg].ref.count(".") != 1:
                raise DagError(f"{where}: input {arg!r} must be written 'stage.output', got {inputs[arg].ref!r}")
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "groups", groups)
        clash = set(inputs) & set(self.sources)
        if clash or {"p", "partition", "workdir"} & (set(inputs) | set(self.sources)):
            raise DagError(f"{where}: argument names clash: {sorted(clash) or ['p/partition']}")
        sig = inspect.signature(self.fn)
        accepts_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
        grouped = {m for ms in groups.values() for m in ms}
        needed = [*(a for a in inputs if a not in grouped), *groups, *self.sources, "p",
                  *(["workdir"] if self.resumable else [])]
        missing = [a for a in needed if a not in sig.parameters]
        if missing and not accepts_any:
            raise DagError(f"{where}: {self.fn.__name__}() has no argument(s) {missing}")

    def units_per_call(self, params: Any) -> int:
        """How many units one call of :attr:`batch` takes with these params (1: no batching)."""
        return max(1, int(self.batch_units(params))) if self.batch_units is not None else 1

    @property
    def wants_partition(self) -> bool:
        return "partition" in inspect.signature(self.fn).parameters

    @functools.cached_property
    def code_digest(self) -> str:
        """The digest of the code that computes this stage (:mod:`vln3d.pipeline.code`: comments
        and docstrings left out, helpers found through imports): recorded, not keyed; status
        reports drift."""
        return code_digest(self.fn, self.code, self.code_roots)

    @functools.cached_property
    def legacy_code_digest(self) -> str:
        """How stores made before issue 17 digested the same source (whole files, listed modules)."""
        return legacy_code_digest(self.fn, self.code)

    def code_is_current(self, recorded: str | None) -> bool:
        """Whether a run record's code digest names the code as it is now (either way of digesting);
        an engine asks its own :class:`~vln3d.pipeline.code.CodeDigests` instead (cached in the store)."""
        return CodeDigests().is_current(self, recorded)

    @property
    def doc(self) -> str:
        """The stage function's first paragraph, on one line, without reST markup (``x`` -> x)."""
        first = (inspect.getdoc(self.fn) or "").split("\n\n", 1)[0]
        return " ".join(first.split()).replace("``", "")
