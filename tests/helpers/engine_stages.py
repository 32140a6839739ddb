"""Small stages for engine tests: a chain viewpoint -> viewpoint -> scan -> all, plus sources.

Test-only side channel: when $VLN3D_TEST_LOG is set, every computation appends
"<stage> <partition>" to it, so tests can tell computed from cached partitions.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vln3d.pipeline import Array, Dataset, Json, Partition, Pipeline, Source, SourceContext, Stage


def log(stage: str, partition: str) -> None:
    path = os.environ.get("VLN3D_TEST_LOG")
    if path:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.write(fd, f"{stage} {partition}\n".encode())
        os.close(fd)


@dataclass(frozen=True)
class DataParams:
    scans: int = 2
    viewpoints: int = 4


def partitions(p: DataParams, data_root: Path) -> dict[str, list[str]]:
    return {f"s{i}": [f"v{j}" for j in range(p.viewpoints)] for i in range(p.scans)}


@dataclass(frozen=True)
class GenParams:
    n: int = 8
    seed: int = 0
    sleep_s: float = 0.0
    fail: tuple[str, ...] = ()
    crash: tuple[str, ...] = ()  # the worker process dies (os._exit) on these partitions
    label: str = "unused"  # changes the key, never the bytes (early-cutoff tests)
    note: str = field(default="", metadata={"key": False})


def gen(p: GenParams, partition: Partition) -> dict[str, np.ndarray]:
    """Seeded random numbers per viewpoint."""
    log("gen", partition.id)
    if partition.id in p.fail:
        raise ValueError(f"synthetic failure of {partition.id}")
    if partition.id in p.crash:
        os._exit(3)
    if p.sleep_s:
        time.sleep(p.sleep_s)
    rng = np.random.default_rng(partition.seed(p.seed))
    return {"x": rng.standard_normal(p.n).astype(np.float32)}


@dataclass(frozen=True)
class SquareParams:
    offset: float = 0.0
    wrong_dtype: bool = False


def square(x: np.ndarray, p: SquareParams, partition: Partition) -> dict[str, np.ndarray]:
    """x**2 + offset."""
    log("square", partition.id)
    y = np.asarray(x) ** 2 + p.offset
    return {"y": y.astype(np.float64 if p.wrong_dtype else np.float32)}


@dataclass(frozen=True)
class TotalParams:
    scale: float = 1.0


def total(y: Mapping[str, np.ndarray], p: TotalParams, partition: Partition) -> dict[str, np.ndarray]:
    """Sum over a scan's viewpoints."""
    log("total", partition.id)
    s = sum(float(np.sum(y[k])) for k in sorted(y)) * p.scale
    return {"sum": np.array([s], dtype=np.float64)}


@dataclass(frozen=True)
class SummaryParams:
    digits: int = 6


def summary(sums: Mapping[str, np.ndarray], p: SummaryParams, partition: Partition) -> dict[str, object]:
    """All scans' sums in one JSON document."""
    log("summary", partition.id)
    return {"doc": {scan: round(float(sums[scan][0]), p.digits) for scan in sorted(sums)}}


CHAIN = (
    Stage("gen", gen, version="1", per="viewpoint", params=GenParams,
          outputs={"x": Array(np.float32, ndim=1)}),
    Stage("square", square, version="1", per="viewpoint", params=SquareParams,
          inputs={"x": "gen.x"}, outputs={"y": Array(np.float32, ndim=1)}),
    Stage("total", total, version="1", per="scan", params=TotalParams,
          inputs={"y": "square.y"}, outputs={"sum": Array(np.float64, shape=(1,))}),
    Stage("summary", summary, version="1", per="all", params=SummaryParams,
          inputs={"sums": "total.sum"}, outputs={"doc": Json()}),
)

PIPELINE = Pipeline(CHAIN, Dataset(partitions, DataParams))


@dataclass(frozen=True)
class ReadParams:
    suffix: str = ".txt"
    sleep_s: float = 0.0  # before reading (a test edits the file meanwhile)


def resolve_text(part: Partition, p: ReadParams, ctx: SourceContext) -> dict[str, Path]:
    return {f"{part.scan}/{part.viewpoint}{p.suffix}": ctx.data_root / part.scan / f"{part.viewpoint}{p.suffix}"}


def read_text(text: Mapping[str, Path], p: ReadParams, partition: Partition) -> dict[str, np.ndarray]:
    """The bytes of one viewpoint's text file."""
    log("read_text", partition.id)
    if p.sleep_s:
        time.sleep(p.sleep_s)
    (path,) = text.values()
    return {"data": np.frombuffer(path.read_bytes(), dtype=np.uint8).copy()}


SOURCE_PIPELINE = Pipeline(
    (Stage("read_text", read_text, version="1", per="viewpoint", params=ReadParams,
           sources={"text": Source(resolve_text)}, outputs={"data": Array(np.uint8, ndim=1)}),),
    Dataset(partitions, DataParams),
)


@dataclass(frozen=True)
class TrainParams:
    steps: int = 20
    sleep_s: float = 0.0


def train(sums: Mapping[str, np.ndarray], p: TrainParams, workdir: Path) -> dict[str, object]:
    """A resumable "training" loop: one checkpoint per step in ``workdir``."""
    ckpt = workdir / "step.json"
    state = {"step": 0, "value": 0.0}
    if ckpt.exists():
        state = __import__("json").loads(ckpt.read_text())
    while state["step"] < p.steps:
        log("train", f"step{state['step']}")
        state["value"] = state["value"] * 0.5 + sum(float(np.asarray(sums[k])[0]) for k in sorted(sums))
        state["step"] += 1
        if p.sleep_s:
            time.sleep(p.sleep_s)
        tmp = workdir / "step.json.tmp"
        tmp.write_text(__import__("json").dumps(state))
        os.replace(tmp, ckpt)
    return {"model": {"value": round(state["value"], 6), "steps": state["step"]}}


TRAIN_PIPELINE = Pipeline(
    (*CHAIN, Stage("train", train, version="1", per="all", params=TrainParams, inputs={"sums": "total.sum"},
                   outputs={"model": Json()}, resumable=True)),
    Dataset(partitions, DataParams),
)


# The chain with `square` declared machine-dependent (as float training is): its outputs, and the
# keys and outputs of everything downstream, read "machine-dependent" in portable manifests.
MACHINE_PIPELINE = Pipeline((CHAIN[0], dataclasses.replace(CHAIN[1], portable=False), *CHAIN[2:]),
                            Dataset(partitions, DataParams))


@dataclass(frozen=True)
class FeatParams:
    channels: int = 8


def fake_encode(y: Mapping[str, np.ndarray], p: FeatParams, partition: Partition) -> dict[str, object]:
    """An ``encode`` look-alike (per scan: features (N, 16, C) float16 + index) for export tests."""
    ids = sorted(y)
    feats = np.stack([np.resize(np.asarray(y[k], np.float16), (16, p.channels)) for k in ids])
    return {"features": feats, "index": {"viewpoints": [k.split("/")[1] for k in ids]}}


EXPORT_PIPELINE = Pipeline(
    (*CHAIN[:2], Stage("encode", fake_encode, version="1", per="scan", params=FeatParams, inputs={"y": "square.y"},
                       outputs={"features": Array(np.float16, ndim=3), "index": Json()})),
    Dataset(partitions, DataParams),
)


@dataclass(frozen=True)
class HalfParams:
    divisor: float = 2.0
    fail: tuple[str, ...] = ()


def half(y: np.ndarray, p: HalfParams, partition: Partition) -> dict[str, np.ndarray]:
    """y / divisor (reads a transient stage's output)."""
    log("half", partition.id)
    if partition.id in p.fail:
        raise ValueError(f"synthetic failure of half@{partition.id}")
    return {"z": (np.asarray(y) / p.divisor).astype(np.float32)}


# gen -> square (transient: recorded, handed on in the worker, not stored) -> half -> total
TRANSIENT_PIPELINE = Pipeline(
    (CHAIN[0], dataclasses.replace(CHAIN[1], transient=True),
     Stage("half", half, version="1", per="viewpoint", params=HalfParams, inputs={"y": "square.y"},
           outputs={"z": Array(np.float32, ndim=1)}),
     Stage("total", total, version="1", per="scan", params=TotalParams, inputs={"y": "half.z"},
           outputs={"sum": Array(np.float64, shape=(1,))})),
    Dataset(partitions, DataParams),
)


@dataclass(frozen=True)
class BatchParams:
    units: int = field(default=3, metadata={"key": False})  # units per batch call (1: none): not in the key
    fail: tuple[str, ...] = ()


def _bsq_one(x: np.ndarray, p: BatchParams, partition: Partition) -> dict[str, np.ndarray]:
    if partition.id in p.fail:
        raise ValueError(f"synthetic failure of bsq@{partition.id}")
    return {"y": (np.asarray(x) ** 2).astype(np.float32)}


def bsq(x: np.ndarray, p: BatchParams, partition: Partition) -> dict[str, np.ndarray]:
    """x**2, one unit at a time (a batch call below does several)."""
    log("bsq", partition.id)
    return _bsq_one(x, p, partition)


def bsq_batch(calls: list[dict]) -> list[dict[str, np.ndarray]]:
    """x**2 of several units in one call."""
    log("bsq-batch", ",".join(kw["partition"].id for kw in calls))
    return [_bsq_one(kw["x"], kw["p"], kw["partition"]) for kw in calls]


# gen -> bsq (batched across viewpoints: `units` a call) -> total
BATCH_PIPELINE = Pipeline(
    (CHAIN[0],
     Stage("bsq", bsq, version="1", per="viewpoint", params=BatchParams, inputs={"x": "gen.x"},
           outputs={"y": Array(np.float32, ndim=1)}, batch=bsq_batch, batch_units=lambda p: p.units),
     Stage("total", total, version="1", per="scan", params=TotalParams, inputs={"y": "bsq.y"},
           outputs={"sum": Array(np.float64, shape=(1,))})),
    Dataset(partitions, DataParams),
)
