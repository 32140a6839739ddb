"""Artifact kinds: how one declared output is validated, stored and read back.

Each kind turns a stage's return value into published objects plus a small JSON description
(kind, digest, dtype, shape, bytes) kept in run records and manifests, and turns that
description back into a lazy, read-only value. Every read hashes the object once per process,
so a flipped byte fails loudly instead of returning wrong data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import orjson

from vln3d.store.mcap_io import McapLog, summarize_mcap, write_mcap
from vln3d.store.objects import ObjectStore, digest_bytes

Meta = dict[str, Any]


def _save_npy(store: ObjectStore, arr: np.ndarray) -> Meta:
    arr = np.ascontiguousarray(arr)
    with store.writer("npy") as w:
        np.lib.format.write_array(w, arr, allow_pickle=False)
    return {"digest": w.digest, "dtype": arr.dtype.str, "shape": list(arr.shape), "bytes": w.nbytes}


def _load_npy(store: ObjectStore, digest: str) -> np.ndarray:
    path = store.check(digest, "npy")
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except ValueError:  # zero-size arrays cannot be memory-mapped
        return np.load(path, allow_pickle=False)


@dataclass(frozen=True)
class Array:
    """A dense tensor stored as a self-describing .npy, read back as a read-only memmap."""

    dtype: Any
    ndim: int | None = None
    shape: tuple[int | None, ...] | None = None
    kind: ClassVar[str] = "array"

    def describe(self) -> str:
        shape = self.shape if self.shape is not None else f"ndim={self.ndim}"
        return f"array[{np.dtype(self.dtype).name}, {shape}]"

    def problem(self, value: Any) -> str | None:
        """Why ``value`` does not fit this declaration, or None."""
        if not isinstance(value, np.ndarray):
            return f"expected a numpy array, got {type(value).__name__}"
        if value.dtype != np.dtype(self.dtype):
            return f"has dtype {value.dtype.name}, declared {np.dtype(self.dtype).name}"
        if self.ndim is not None and value.ndim != self.ndim:
            return f"has {value.ndim} dimensions, declared {self.ndim}"
        if self.shape is not None and (
            len(self.shape) != value.ndim
            or any(s is not None and s != v for s, v in zip(self.shape, value.shape, strict=True))
        ):
            return f"has shape {value.shape}, declared {self.shape}"
        return None

    def save(self, store: ObjectStore, value: np.ndarray) -> Meta:
        return {"kind": self.kind, **_save_npy(store, value)}



@dataclass(frozen=True)
class Compressed:
    """A dense tensor stored as a zstd-compressed .npy (label maps): lossless and compact, read
    back whole (not memory-mapped)."""

    dtype: Any
    ndim: int | None = None
    level: int = 9
    kind: ClassVar[str] = "compressed"

    def describe(self) -> str:
        return f"compressed[{np.dtype(self.dtype).name}, ndim={self.ndim}]"

    def problem(self, value: Any) -> str | None:
        return Array(self.dtype, self.ndim).problem(value)

    def save(self, store: ObjectStore, value: np.ndarray) -> Meta:
        import io

        import zstandard

        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.ascontiguousarray(value), allow_pickle=False)
        data = zstandard.ZstdCompressor(level=self.level).compress(buf.getvalue())
        return {"kind": self.kind, "digest": store.put_bytes(data, "npy.zst"), "dtype": value.dtype.str,
                "shape": list(value.shape), "bytes": len(data)}


def _load_compressed(store: ObjectStore, digest: str) -> np.ndarray:
    import io

    import zstandard

    raw = zstandard.ZstdDecompressor().decompress(store.check(digest, "npy.zst").read_bytes())
    return np.load(io.BytesIO(raw), allow_pickle=False)


@dataclass(frozen=True)
class RaggedValue:
    """Ragged rows in CSR form: row i is ``values[offsets[i]:offsets[i+1]]``."""

    values: np.ndarray
    offsets: np.ndarray

    @classmethod
    def from_rows(cls, rows: Sequence[np.ndarray], dtype: Any, inner: tuple[int, ...] = ()) -> RaggedValue:
        lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
        offsets = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if rows:
            values = np.concatenate([np.asarray(r, dtype=dtype) for r in rows])
        else:
            values = np.zeros((0, *inner), dtype=dtype)
        return cls(values, offsets)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> np.ndarray:
        if not -len(self) <= i < len(self):
            raise IndexError(f"row {i} out of range for {len(self)} rows")
        i %= len(self)
        return self.values[int(self.offsets[i]) : int(self.offsets[i + 1])]


@dataclass(frozen=True)
class Ragged:
    """Variable-length rows (point clouds, sparse voxels) as two .npy objects: values + offsets."""

    dtype: Any
    ndim: int = 1
    kind: ClassVar[str] = "ragged"

    def describe(self) -> str:
        return f"ragged[{np.dtype(self.dtype).name}, ndim={self.ndim}]"

    def problem(self, value: Any) -> str | None:
        if not isinstance(value, RaggedValue):
            return f"expected a RaggedValue, got {type(value).__name__}"
        v, o = value.values, value.offsets
        if v.dtype != np.dtype(self.dtype):
            return f"has dtype {v.dtype.name}, declared {np.dtype(self.dtype).name}"
        if v.ndim != self.ndim:
            return f"has {v.ndim}-dimensional values, declared {self.ndim}"
        if o.dtype != np.int64 or o.ndim != 1 or len(o) == 0 or o[0] != 0 or o[-1] != len(v):
            return "has malformed offsets (need int64, starting at 0, ending at len(values))"
        if np.any(np.diff(o) < 0):
            return "has decreasing offsets"
        return None

    def save(self, store: ObjectStore, value: RaggedValue) -> Meta:
        vals = _save_npy(store, value.values)
        offs = _save_npy(store, value.offsets)
        digest = digest_bytes(orjson.dumps([vals["digest"], offs["digest"]]))
        return {
            "kind": self.kind, "digest": digest, "dtype": vals["dtype"], "shape": vals["shape"],
            "rows": len(value), "bytes": vals["bytes"] + offs["bytes"],
            "values": vals["digest"], "offsets": offs["digest"],
        }



@dataclass(frozen=True)
class Json:
    """A small JSON document (summaries, metrics), stored canonically (sorted keys)."""

    kind: ClassVar[str] = "json"

    def describe(self) -> str:
        return "json"

    def problem(self, value: Any) -> str | None:
        try:
            orjson.dumps(value, option=orjson.OPT_SORT_KEYS)
        except TypeError as e:
            return f"is not JSON-serialisable ({e})"
        return None

    def save(self, store: ObjectStore, value: Any) -> Meta:
        data = orjson.dumps(value, option=orjson.OPT_SORT_KEYS | orjson.OPT_INDENT_2)
        return {"kind": self.kind, "digest": store.put_bytes(data, "json"), "bytes": len(data)}



@dataclass(frozen=True)
class Mcap:
    """An MCAP file of JSON messages with registered schemas and a provenance record."""

    kind: ClassVar[str] = "mcap"

    def describe(self) -> str:
        return "mcap"

    def problem(self, value: Any) -> str | None:
        return None if isinstance(value, McapLog) else f"expected an McapLog, got {type(value).__name__}"

    def save(self, store: ObjectStore, value: McapLog, provenance: dict[str, str] | None = None) -> Meta:
        tmp = store.new_tmp_path("mcap")
        write_mcap(value, tmp, provenance or {})
        size = tmp.stat().st_size
        digest = store.put_file(tmp, "mcap")
        return {"kind": self.kind, "digest": digest, "bytes": size, "topics": value.topic_counts()}



@dataclass(frozen=True)
class Blob:
    """Opaque bytes with a file extension (safetensors, png); read back as a read-only path."""

    ext: str = "bin"
    kind: ClassVar[str] = "blob"

    def describe(self) -> str:
        return f"blob[.{self.ext}]"

    def problem(self, value: Any) -> str | None:
        return None if isinstance(value, bytes) else f"expected bytes, got {type(value).__name__}"

    def save(self, store: ObjectStore, value: bytes) -> Meta:
        return {"kind": self.kind, "digest": store.put_bytes(value, self.ext), "bytes": len(value),
                "ext": self.ext}



OutputSpec = Array | Compressed | Ragged | Json | Mcap | Blob


def object_refs(meta: Meta) -> list[tuple[str, str]]:
    """The (digest, ext) of every object an output description points at."""
    kind = meta["kind"]
    if kind == "array":
        return [(meta["digest"], "npy")]
    if kind == "ragged":
        return [(meta["values"], "npy"), (meta["offsets"], "npy")]
    if kind == "json":
        return [(meta["digest"], "json")]
    if kind == "compressed":
        return [(meta["digest"], "npy.zst")]
    if kind == "mcap":
        return [(meta["digest"], "mcap")]
    return [(meta["digest"], meta.get("ext", "bin"))]


def missing_objects(objects: ObjectStore, rec: dict[str, Any]) -> list[str]:
    """The outputs of a run record whose objects are not in the store (by name; empty when whole)."""
    return [name for name, meta in rec["outputs"].items()
            if not all(objects.has(d, ext) for d, ext in object_refs(meta))]


def describe_object(store: ObjectStore, path: Path) -> dict[str, Any]:
    """A short description of one stored object file for ``pipeline inspect sha256:...``."""
    info: dict[str, Any] = {"path": str(path), "bytes": path.stat().st_size}
    if path.suffix == ".npy":
        arr = np.load(path, mmap_mode="r", allow_pickle=False) if path.stat().st_size else None
        if arr is not None:
            info.update(dtype=arr.dtype.name, shape=list(arr.shape))
    elif path.suffix == ".mcap":
        info.update(summarize_mcap(path))
    return info


def load_artifact(store: ObjectStore, meta: Meta) -> Any:
    """Read back one output from its description (memmaps for arrays), verifying its bytes."""
    kind = meta["kind"]
    if kind == "array":
        return _load_npy(store, meta["digest"])
    if kind == "ragged":
        return RaggedValue(_load_npy(store, meta["values"]), _load_npy(store, meta["offsets"]))
    if kind == "compressed":
        return _load_compressed(store, meta["digest"])
    if kind == "json":
        return orjson.loads(store.check(meta["digest"], "json").read_bytes())
    if kind == "mcap":
        return store.check(meta["digest"], "mcap")
    return store.check(meta["digest"], meta.get("ext", "bin"))
