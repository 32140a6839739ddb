"""Canonical JSON and cache keys.

key = sha256(canonical JSON of {key_schema, stage, version, partition, params digest, input
digests, source digests}). Canonical = sorted keys, compact, UTF-8, no NaN/inf, dataclasses via
their fields; anything else (numpy scalars, paths, objects) is an error, never pickled.
A Params field with ``metadata={"key": False}`` (e.g. a local model directory whose files are
hashed by content as a source) is recorded but left out of the key. ``metadata={"key":
"non_default"}`` keys a field only when it differs from its default, so adding a field whose
default reproduces the old behaviour leaves existing keys (and caches) valid. ``{"key":
("unless_equal", "other")}`` keys a field only when it differs from its sibling field ``other``
(a setting that used to follow ``other``: ``train_navigator.model.view_angles`` followed
``positions``). All of them hold in nested params too (``train_navigator.schedule.il_norm``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import orjson

from vln3d.errors import Vln3dError
from vln3d.hashing import UnhashableError, canonical_bytes, sha256_hex, to_canonical

KEY_SCHEMA = 1
__all__ = ["KEY_SCHEMA", "UnhashableError", "cache_key", "canonical_bytes", "keyed_params", "params_digest",
           "sha256_hex", "to_canonical", "tree_digest"]


def keyed_params(params: Any, where: str) -> dict[str, Any]:
    """The part of a Params instance that goes into keys (fields not marked key=False)."""
    if not (dataclasses.is_dataclass(params) and not isinstance(params, type)):
        raise UnhashableError(f"{where}: params must be a dataclass instance, got {type(params).__name__}")
    return _keyed_fields(params, where)


def _keyed_fields(obj: Any, where: str) -> dict[str, Any]:
    """A dataclass's keyed fields; nested dataclasses (``schedule``, ``rl``) the same way, so
    their fields' ``key`` metadata holds at any depth."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if not _keyed(f, value, where):
            continue
        if isinstance(f.metadata.get("key"), tuple) and value == _sibling(obj, f, where):
            continue
        nested = dataclasses.is_dataclass(value) and not isinstance(value, type)
        out[f.name] = _keyed_fields(value, f"{where}.{f.name}") if nested else to_canonical(value, f"{where}.{f.name}")
    return out


def _sibling(obj: Any, f: dataclasses.Field, where: str) -> Any:
    """The value of the field an ``("unless_equal", other)`` field is compared with."""
    mode = f.metadata["key"]
    if len(mode) != 2 or mode[0] != "unless_equal" or mode[1] not in {g.name for g in dataclasses.fields(obj)}:
        raise UnhashableError(f"{where}.{f.name}: key={mode!r}: use ('unless_equal', <a sibling field>)")
    return getattr(obj, mode[1])


def _keyed(f: dataclasses.Field, value: Any, where: str) -> bool:
    mode = f.metadata.get("key", True)
    if isinstance(mode, tuple):
        return True  # compared with its sibling by the caller
    if mode == "non_default":
        if f.default is not dataclasses.MISSING:
            return value != f.default
        if f.default_factory is not dataclasses.MISSING:
            return value != f.default_factory()
        raise UnhashableError(f"{where}.{f.name}: key='non_default' needs a default (or default_factory)")
    return bool(mode)


def params_digest(params: Any, where: str) -> str:
    return sha256_hex(orjson.dumps(keyed_params(params, where), option=orjson.OPT_SORT_KEYS))


def cache_key(stage: str, version: str, partition: str, params_dig: str,
              inputs: dict[str, str], sources: dict[str, str]) -> str:
    """The cache key of one (stage, partition) given its params and input content digests."""
    doc = {
        "key_schema": KEY_SCHEMA, "stage": stage, "version": version, "partition": partition,
        "params": params_dig, "inputs": inputs, "sources": sources,
    }
    return sha256_hex(orjson.dumps(doc, option=orjson.OPT_SORT_KEYS))


def tree_digest(items: dict[str, str]) -> str:
    """One digest for a mapping of partition -> digest (inputs of a coarser stage)."""
    return sha256_hex(orjson.dumps(sorted(items.items())))


def key_problem(rec: dict[str, Any]) -> tuple[str, str]:
    """(the key a run record's content makes, "") or ("", why it cannot make one): what a reader of
    a record it did not write checks, since a key is recomputable and its outputs are not."""
    try:
        return cache_key(rec["stage"], rec["version"], rec["partition"], rec["params_digest"], rec["inputs"],
                         rec["sources"]), ""
    except (KeyError, TypeError, ValueError, Vln3dError) as e:
        return "", f"it lacks what its key is made of ({type(e).__name__}: {e})"
