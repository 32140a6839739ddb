"""``pipeline inspect``: what is stored, and one unit or object in detail."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vln3d import digests
from vln3d.config import build
from vln3d.digests import is_digest
from vln3d.errors import Vln3dError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.read import first_unit, manifest_records, unit_record, unit_values
from vln3d.pipeline.status import status
from vln3d.store.codecs import describe_object, output_stats, unstored


def listing(engine: Engine, target: str) -> list[dict[str, str]] | None:
    """The units a target names when it names several: a bare stage or ``stage@*`` of a finer
    stage (all its units), or ``stage@scan`` of a per-viewpoint stage (that scan's); each with its state and cause, as
    ``status`` sees them for the current config. None when the target is one unit."""
    name, _, pid = target.partition("@")
    stage = engine.pipeline.stage(name)
    if pid == "*" and stage.per != "all":
        pid = ""  # every unit of a finer stage
    if pid and not (stage.per == "viewpoint" and "/" not in pid):
        return None
    scan = pid or None
    if scan is not None and scan not in engine.universe:
        raise Vln3dError(f"{target!r}: no scan {scan!r} in the dataset ({len(engine.universe)} scans)")
    return [u for row in status(engine, [stage.name]) if scan is None or row.scan == scan for u in row.units]


def overview(engine: Engine) -> list[dict[str, Any]]:
    """Every stage with version, granularity and its recorded outputs: shape, dtype and the bytes
    the store holds, from the run records the manifests name (a portable manifest writes
    "machine-dependent" for float training's sizes; the records know them), and how many are
    not stored (transient: recorded, recomputed when read)."""
    rows = []
    for s in engine.pipeline.order:
        records, _ = manifest_records(engine.store_root, engine.manifests_root, s.name)
        outputs = {}
        for name, spec in s.outputs.items():
            metas = [(r["outputs"][name], name in unstored(r)) for r in records.values() if name in r["outputs"]]
            first = metas[0][0] if metas else {}
            outputs[name] = {
                "declared": spec.describe(), "dtype": first.get("dtype"),
                "example_shape": first.get("shape"), "artifacts": len(metas),
                "bytes": sum(m["bytes"] for m, gone in metas if not gone and isinstance(m.get("bytes"), int)),
                "not_stored": sum(gone for _, gone in metas),
            }
        rows.append({"stage": s.name, "version": s.version, "per": s.per, "doc": s.doc,
                     "partitions": len(records), "outputs": outputs})
    return rows


def render_view(engine: Engine, address: str, kind: str, path: Path) -> str:
    """Write the stage's ``kind`` picture/export (png, ply) of one unit to ``path``; a bare stage
    name means its first partition. Returns the unit's address (which viewpoint it shows)."""
    if "@" not in address:
        address = first_unit(engine, address)
    stage, rec = unit_record(engine, address)
    fn = stage.views.get(kind)
    if fn is None:
        have = ", ".join(f"{s.name} ({'/'.join(s.views)})" for s in engine.pipeline.stages if s.views) or "none"
        raise Vln3dError(f"stage {stage.name!r} has no --{kind} view; stages with views: {have}")
    outputs = unit_values(engine, rec)
    params = build(stage.params, rec["params"], f"run record {rec['key']}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fn(outputs, params, path)
    return address


def unit_detail(engine: Engine, address: str) -> dict[str, Any]:
    """One unit's record (params, inputs, provenance) and its outputs with statistics."""
    stage, rec = unit_record(engine, address)
    outputs = {}
    values = unit_values(engine, rec)  # a transient output (not kept) is recomputed
    for name, meta in rec["outputs"].items():
        outputs[name] = {"kind": meta["kind"], "digest": meta["digest"], "bytes": meta["bytes"],
                         **({"stored": False} if name in unstored(rec) else {}), **output_stats(meta, values[name])}
    return {"unit": address, "key": rec["key"], "stage": stage.name, "version": rec["version"],
            "code": rec["code"], "code_current": engine.code.is_current(stage, rec["code"]),
            "params": rec["params"], "inputs": rec["inputs"], "sources": rec["sources"],
            "env": rec["env"], "timing": rec["timing"], "outputs": outputs}


MIN_PREFIX = 6  # hex digits of a digest prefix (git takes 4; a store holds millions of names)


def resolve_digest(engine: Engine, text: str) -> str:
    """``sha256:<64 hex>``, or a prefix of one as the CLI prints them (``sha256:<12 hex>...``, with
    or without ``sha256:``, at least :data:`MIN_PREFIX` digits) -> the one object or run record of
    the store it names; none or several (named) is an error."""
    hexd = text[len(digests.PREFIX):] if text.startswith(digests.PREFIX) else text
    hexd = hexd.rstrip(".").lower()
    if is_digest(digests.name(hexd)):
        return digests.name(hexd)
    if len(hexd) < MIN_PREFIX or any(c not in "0123456789abcdef" for c in hexd):
        raise Vln3dError(f"{text!r} is not a digest or a prefix of one (sha256:<hex>, at least {MIN_PREFIX} hex "
                         "digits)")
    found = set()
    for folder, pattern in ((engine.records.runs / hexd[:2], f"{hexd}*.json"),
                            (engine.objects.objects / hexd[:2], f"{hexd[2:]}*")):
        if folder.is_dir():
            for p in folder.glob(pattern):
                name = p.name.split(".", 1)[0]
                found.add(digests.name(name if folder.parent.name == "runs" else hexd[:2] + name))
    if not found:
        raise Vln3dError(f"{text}: no object or run record of store {engine.store_root} starts with it")
    if len(found) > 1:
        shown = ", ".join(sorted(found)[:5])
        raise Vln3dError(f"{text} is ambiguous: {len(found)} names start with it ({shown}); give more digits")
    return found.pop()


def object_detail(engine: Engine, digest: str) -> dict[str, Any]:
    """A stored object, or a run record, by ``sha256:...`` or a unique prefix of it."""
    digest = resolve_digest(engine, digest)
    rec = engine.records.read(digest)
    if rec is not None:
        return {"record": rec}
    path = engine.objects.find(digest)
    if path is None:
        raise Vln3dError(f"{digest}: no such object or run record in {engine.store_root}")
    return {"object": digest, **describe_object(engine.objects, path)}
