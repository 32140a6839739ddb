"""Which bytes of a run are the same on every CPU, and the manifest view that keeps only those.

A stage declares ``portable`` (a bool, or a function of its params): given the same inputs its
outputs are the same bytes on any x86-64 CPU with the pinned libraries (the geometric stages,
the mesh oracle), or they are only deterministic on one machine (float training and inference
in torch: kernels differ per instruction set and thread count). Portability flows down the DAG:

- a unit's **outputs** are portable when its stage is and every input it reads is;
- its **key** is portable when every input digest is (sources are files, always portable).

With ``run.manifest_detail: portable`` (the default) a manifest keeps every portable value and,
for machine-dependent ones, what must not move on any machine (version, code digest, params,
sources, output kinds, dtypes and shapes) and writes :data:`MACHINE` in place of digests, so
the committed lock files are the same on every machine. The store's run records keep all
digests; ``manifest_detail: full`` writes them into the manifests too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from vln3d.pipeline.stage import Stage
from vln3d.store.manifests import CONTENT_FIELDS, MACHINE


@dataclass(frozen=True)
class Portability:
    """Of one stage under its params: are its outputs, its key, each input portable?"""

    outputs: bool
    key: bool
    inputs: dict[str, bool]


def stage_is_portable(stage: Stage, params: Any) -> bool:
    """The stage's own declaration, evaluated on its params."""
    p = stage.portable
    return bool(p(params) if callable(p) else p)


def portability(stages: list[Stage], params: dict[str, Any]) -> dict[str, Portability]:
    """Portability of every stage; ``stages`` in dependency order (producers first)."""
    out: dict[str, Portability] = {}
    for s in stages:
        inputs = {arg: out[inp.stage].outputs for arg, inp in s.inputs.items() if inp.stage in out}
        key = all(inputs.values())
        out[s.name] = Portability(stage_is_portable(s, params[s.name]) and key, key, inputs)
    return out


def portable_entry(entry: dict[str, Any], port: Portability) -> dict[str, Any]:
    """``entry`` with every machine-dependent value replaced by :data:`MACHINE` (idempotent)."""
    e = dict(entry)
    if not port.key:
        e["key"] = MACHINE
    e["inputs"] = {k: (v if port.inputs.get(k, True) else MACHINE) for k, v in entry.get("inputs", {}).items()}
    if not port.outputs:
        e["outputs"] = {name: _portable_meta(meta) for name, meta in entry.get("outputs", {}).items()}
    return e


def _portable_meta(meta: dict[str, Any]) -> dict[str, Any]:
    m = {k: (MACHINE if k in CONTENT_FIELDS else v) for k, v in meta.items()}
    if m.get("kind") != "array" and "bytes" in m:  # an .npy's size follows from dtype and shape
        m["bytes"] = MACHINE
    return m
