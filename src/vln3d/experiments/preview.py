"""`pipeline run --dry` when the run cannot be planned yet (no data root, a checkpoint not there):
what the run would be, from the config alone, and what it would cost.

Per selected stage: its partition kind and how many units it would run (the data root's when it
is there, else Matterport3D's size from the cost table), what it is missing (each checkpoint,
model folder or data by its key) and its projected cost: CPU-hours, GPU-hours and disk from the
per-unit figures of ``vln3d/resources/costs.json`` (docs/paper.md, "Expected cost"), each figure
there marked measured (its command) or assumed (its source). A figure is used only when the
config's params are the ones it was measured at (its ``when``); otherwise the stage's cost says
so. Nothing is hashed, built or run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from vln3d.errors import Vln3dError
from vln3d.pipeline.runner import shared_source_problems

COSTS = "costs.json"


def cost_table() -> dict[str, Any]:
    """The packaged cost table (vln3d/resources/costs.json)."""
    return json.loads(resources.files("vln3d.resources").joinpath(COSTS).read_text())


@dataclass
class StagePreview:
    stage: str
    per: str
    units: int
    unit_name: str
    missing: list[str] = field(default_factory=list)
    cpu_h: float | None = None
    gpu_h: float | None = None
    gpu_h_is_bound: bool = False  # a lower bound (floating-point work at a GPU's peak), not a measurement
    disk_gb: float | None = None
    how: list[str] = field(default_factory=list)
    note: str = ""


@dataclass
class Preview:
    why: str  # why the run could not be planned
    sizes: str  # where the unit counts come from
    stages: list[StagePreview]
    data: list[str] = field(default_factory=list)  # what is missing of the data itself

    def as_dict(self) -> dict[str, Any]:
        return {"ok": True, "dry": True, "preview": True, "why": self.why, "sizes": self.sizes,
                "missing": self.missing(), "stages": [vars(s) for s in self.stages],
                "totals": {k: round(sum(getattr(s, k) or 0.0 for s in self.stages), 2)
                           for k in ("cpu_h", "gpu_h", "disk_gb")}}


    def missing(self) -> list[str]:
        """Everything missing before the run can start, each once: the data, then by stage."""
        out = list(self.data)
        for s in self.stages:
            out += [f"{s.stage}: {m}" for m in s.missing if f"{s.stage}: {m}" not in out]
        return out


def preview(engine: Any, stages: set[str], why: str) -> Preview:
    """What a run of ``stages`` (and what they need) would do and cost; ``why`` says why it could
    not be planned from the data."""
    table = cost_table()
    counts, sizes = _sizes(engine, table)
    data = [] if sizes == "the data root" else [f"the data: {why}" if "data-root" in why or "v1/scans" in why
                                                 else "the data: give --data-root (the folder that holds v1/scans/)"]
    out = []
    for stage in engine.pipeline.order:
        if stage.name not in stages:
            continue
        per = str(stage.per)
        units = counts["scans"] if per == "scan" else counts["viewpoints"] if per == "viewpoint" else 1
        name = {"scan": "scans", "viewpoint": "viewpoints"}.get(per, "unit")
        sp = StagePreview(stage.name, per, units, name, missing=shared_source_problems(engine, stage))
        _cost(sp, engine.params, table, counts, stage.version)
        out.append(sp)
    if any(s.per == "viewpoint" for s in out):  # the engine's own work: planning, hashing, publishing
        eng = table["engine"]
        out.append(StagePreview("(engine)", "viewpoint", counts["viewpoints"], "viewpoints",
                                cpu_h=eng["cpu_s"] * counts["viewpoints"] / 3600, how=[eng["how"]]))
    return Preview(why, sizes, out, data)


def _sizes(engine: Any, table: dict[str, Any]) -> tuple[dict[str, int], str]:
    """(scans, viewpoints) from the data root when it can be read, else the table's Matterport3D."""
    try:
        universe = engine.universe
        return {"scans": len(universe), "viewpoints": sum(len(v) for v in universe.values())}, "the data root"
    except (Vln3dError, OSError):
        scale = table["scale"]
        return {"scans": scale["scans"], "viewpoints": scale["viewpoints"]}, f"Matterport3D ({scale['source']})"


def _matches(when: dict[str, Any], params: dict[str, Any]) -> list[str]:
    """The ``when`` conditions the params do not meet, as 'key: value (measured at ...)'."""
    off = []
    for dotted, want in when.items():
        stage, *path = dotted.split(".")
        value: Any = params.get(stage)
        for part in path:
            value = getattr(value, part, None)
        if isinstance(value, tuple):
            value = list(value)
        if value != want:
            off.append(f"{dotted} is {value!r} (measured at {want!r})")
    return off


def _cost(sp: StagePreview, params: dict[str, Any], table: dict[str, Any], counts: dict[str, int],
          version: str) -> None:
    entry = table["stages"].get(sp.stage)
    if entry is None:
        sp.note = "not in the cost table"
        return
    off = _matches(entry.get("when", {}), params)
    if off:
        sp.note = "no figure at these params: " + "; ".join(off)
        return
    n = _count(sp, entry, params, table, counts)
    if isinstance(entry.get("cpu_s"), dict):  # wall seconds a unit at each thread count: CPU-s = wall x threads
        threads = int(getattr(params[sp.stage], "threads", 1))
        if str(threads) in entry["cpu_s"]:
            sp.cpu_h = entry["cpu_s"][str(threads)] * n * threads / 3600
        else:
            sp.note = f"no CPU figure at threads: {threads} (measured at {', '.join(entry['cpu_s'])})"
    elif "cpu_s" in entry:
        sp.cpu_h = entry["cpu_s"] * n / 3600
    if "gpu_s" in entry:
        sp.gpu_h = entry["gpu_s"] * n / 3600
    elif "gpu_s_min" in entry:
        sp.gpu_h, sp.gpu_h_is_bound = entry["gpu_s_min"] * n / 3600, True
    if "disk_mb" in entry:  # by the stage's version where its layout depends on it (encode_instructions)
        disk = entry["disk_mb"][version] if isinstance(entry["disk_mb"], dict) else entry["disk_mb"]
        sp.disk_gb = disk * n / 1000
    sp.how = [entry["how"]]
    if entry.get("per") not in (None, sp.per) and not sp.note:
        sp.note = f"{n:,.0f} {entry['per']}s"


def _count(sp: StagePreview, entry: dict[str, Any], params: dict[str, Any], table: dict[str, Any],
           counts: dict[str, int]) -> float:
    """How many of the entry's units the stage runs: its partitions, or instructions, steps, iterations."""
    per = entry.get("per", sp.per)
    if per in ("viewpoint", "scan"):
        return float(counts[per + "s"])
    if per == "instruction":
        splits = getattr(params[sp.stage], "splits", ())
        return float(sum(table["instructions"].get(s, 0) for s in splits))
    if per == "step":
        return float(params[sp.stage].steps)
    if per == "iteration":
        s = params[sp.stage].schedule
        branches = 2 if params[sp.stage].visual == "f_sem+rgb" else 1
        return float((s.iterations + s.distill_iterations) * (entry["fused_factor"] if branches == 2 else 1))
    return float(sp.units)


def render(p: Preview) -> str:
    """The preview as the table `pipeline run --dry` prints."""
    lines = ["cannot plan the run from the data yet (what is missing: at the end); what it would be, from the "
             f"config, with units at the size of {p.sizes}:", ""]
    w = max(18, *(len(s.stage) + 1 for s in p.stages))
    lines.append(f"{'stage':<{w}} {'per':<10} {'units':>8} {'CPU-h':>8} {'GPU-h':>9} {'disk GB':>8}   (CPU-h: run "
                 "on the CPU; GPU-h: on one GPU, >= a lower bound)")
    for s in p.stages:
        gpu = "-" if s.gpu_h is None else (">=" if s.gpu_h_is_bound else "") + f"{s.gpu_h:.1f}"
        lines.append(f"{s.stage:<{w}} {s.per:<10} {s.units:>8,} {_f(s.cpu_h):>8} {gpu:>9} {_f(s.disk_gb):>8}"
                     + (f"  ({s.note})" if s.note else ""))
    d = p.as_dict()["totals"]
    lines.append(f"{'total':<{w}} {'':<10} {'':>8} {d['cpu_h']:>8.1f} {d['gpu_h']:>9.1f} {d['disk_gb']:>8.1f}")
    lines += ["", "how each figure was got (docs/paper.md, 'Expected cost of paper.yaml'):"]
    for s in p.stages:
        for how in s.how:
            lines.append(f"  {s.stage}: {how}")
    missing = p.missing()
    lines += ["", "missing before it can run:" if missing else f"nothing missing ({p.why})"]
    lines += [f"  {m}" for m in missing]
    return "\n".join(lines)


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"
