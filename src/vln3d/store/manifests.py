"""Deterministic lock files: ``<manifests>/<stage>/<scan>.lock.json`` (``_all`` for per="all").

A manifest lists, for every partition of one stage in one scan, the last successful run: its
key, version, code digest, params (by digest), input digests and outputs (kind, digest, dtype,
shape, bytes). Sorted keys, no timestamps, hostnames or absolute paths: a rerun that changes
nothing writes nothing. Values that differ between CPUs read ``machine-dependent`` (unless the
run asked for ``manifest_detail: full``), so the same run writes the same manifest anywhere.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import orjson

from vln3d.errors import StoreError
from vln3d.store.records import atomic_write_bytes

ALL_SCANS = "_all"
# Written in place of a value that differs between CPUs (see vln3d.pipeline.portability).
MACHINE = "machine-dependent"
# Output description fields that name objects by content.
CONTENT_FIELDS = ("digest", "values", "offsets")


def names_objects(meta: dict[str, Any]) -> bool:
    """Whether a manifest's output description names its objects (not :data:`MACHINE`)."""
    return any(meta.get(k, MACHINE) != MACHINE for k in CONTENT_FIELDS)


def full_locks_root(store_root: Path, manifests_root: Path) -> Path:
    """Where a store keeps the full lock files (every digest) of one manifests folder:
    ``<store>/manifests/<sha256 of the folder's absolute path, 16 hex>/``. A portable manifest says
    ``machine-dependent`` where this machine's digests are; these name them."""
    tag = hashlib.sha256(str(Path(manifests_root).resolve()).encode()).hexdigest()[:16]
    return Path(store_root) / "manifests" / tag


def masks(portable: Any, full: Any) -> bool:
    """Whether ``portable`` is ``full`` with some values replaced by :data:`MACHINE` (the same
    run seen through a portable manifest), whatever the params that decided which."""
    if portable == MACHINE:
        return True
    if isinstance(portable, dict) and isinstance(full, dict):
        return portable.keys() == full.keys() and all(masks(v, full[k]) for k, v in portable.items())
    return portable == full


def same_run(entry: dict[str, Any], full: dict[str, Any]) -> bool:
    """Whether a manifest entry and a full one (a run record's) name the same run: :func:`masks`, the
    ``code`` line aside. It is provenance (the code that made the entry): the key and the outputs
    are the run; status reports a store's code drift from its own records."""
    return masks({k: v for k, v in entry.items() if k != "code"}, {k: v for k, v in full.items() if k != "code"})


def full_entry(store_root: Path, manifests_root: Path, stage: str, scan: str, pid: str,
               entry: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest ``entry`` with every digest: itself when it names them all, else this store's
    full-lock entry of the same run (:func:`masks`), or None when the store has none."""
    if entry.get("key") != MACHINE and all(names_objects(m) for m in entry.get("outputs", {}).values()):
        return entry
    lock = read_manifest(manifest_path(full_locks_root(store_root, manifests_root), stage, scan)) or {}
    full = lock.get("partitions", {}).get(pid)
    return full if full is not None and same_run(entry, full) else None


def entry_from_record(rec: dict[str, Any]) -> dict[str, Any]:
    """The manifest entry of one run record (no timestamps, hosts or absolute paths)."""
    return {
        "key": rec["key"], "version": rec["version"], "code": rec["code"],
        "params": rec["params_digest"], "inputs": rec["inputs"], "sources": rec["sources"],
        "outputs": rec["outputs"],
    }


def manifest_path(root: Path, stage: str, scan: str) -> Path:
    return Path(root) / stage / f"{scan}.lock.json"


def read_manifest(path: Path) -> dict[str, Any] | None:
    """A manifest's content, or None when it does not exist; a corrupt one is an error."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError as e:
        raise StoreError(f"manifest {path} is not valid JSON ({e}); restore it from git "
                         f"(or delete it: the next run rewrites it from the store's records)") from None


def encode_manifest(doc: dict[str, Any]) -> bytes:
    return orjson.dumps(doc, option=orjson.OPT_SORT_KEYS | orjson.OPT_INDENT_2) + b"\n"


def write_manifest(path: Path, doc: dict[str, Any]) -> bool:
    """Write ``doc`` if its bytes differ from what is on disk; True when the file changed."""
    data = encode_manifest(doc)
    try:
        if path.read_bytes() == data:
            return False
    except FileNotFoundError:
        pass
    atomic_write_bytes(path, data, durable=False)
    return True


def iter_manifests(root: Path):
    """Every (stage, scan, path) manifest under ``root``."""
    root = Path(root)
    if not root.is_dir():
        return
    for stage_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for p in sorted(stage_dir.glob("*.lock.json")):
            yield stage_dir.name, p.name.removesuffix(".lock.json"), p
