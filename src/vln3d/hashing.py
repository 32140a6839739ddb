"""Canonical JSON and sha256 digests: the one place values become bytes to hash (a leaf module).

Canonical = sorted keys, compact, UTF-8, no NaN/inf, dataclasses via their fields; anything else
(numpy scalars, paths, objects) is an error, never pickled. Cache keys (:mod:`vln3d.pipeline.keys`),
object names (:mod:`vln3d.store.objects`) and the synthetic dataset's folder name all use it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Any

import orjson


class UnhashableError(TypeError):
    """A value that has no canonical JSON form."""


def to_canonical(value: Any, where: str = "value") -> Any:
    """Plain JSON data equal to ``value``, validated; raises UnhashableError naming ``where``."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise UnhashableError(f"{where}: {value!r} is not finite and cannot be hashed")
        return value
    if isinstance(value, list | tuple):
        return [to_canonical(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise UnhashableError(f"{where}: key {k!r} is not a string")
            out[k] = to_canonical(v, f"{where}.{k}")
        return out
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_canonical(getattr(value, f.name), f"{where}.{f.name}")
                for f in dataclasses.fields(value)}
    raise UnhashableError(
        f"{where}: {type(value).__name__} {value!r} has no canonical form "
        "(use str/int/float/bool/list/dict; declare files as sources)"
    )


def canonical_bytes(value: Any, where: str = "value") -> bytes:
    """Canonical JSON bytes of ``value``."""
    return orjson.dumps(to_canonical(value, where), option=orjson.OPT_SORT_KEYS)


def sha256_hex(data: bytes) -> str:
    """``sha256:<hex>`` of a byte string."""
    return "sha256:" + hashlib.sha256(data).hexdigest()
