"""What a stage declares it returns: one class per artifact kind, pure data (no I/O).

A declaration describes and validates a value (``describe``, ``problem``); how a kind is stored
and read back is the store's business (:mod:`vln3d.store.codecs`, one codec per ``kind``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import orjson

from vln3d.formats.mcap_log import McapLog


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


@dataclass(frozen=True)
class Mcap:
    """An MCAP file of JSON messages with registered schemas and a provenance record."""

    kind: ClassVar[str] = "mcap"

    def describe(self) -> str:
        return "mcap"

    def problem(self, value: Any) -> str | None:
        return None if isinstance(value, McapLog) else f"expected an McapLog, got {type(value).__name__}"


@dataclass(frozen=True)
class Blob:
    """Opaque bytes with a file extension (safetensors, png); read back as a read-only path."""

    ext: str = "bin"
    kind: ClassVar[str] = "blob"

    def describe(self) -> str:
        return f"blob[.{self.ext}]"

    def problem(self, value: Any) -> str | None:
        return None if isinstance(value, bytes) else f"expected bytes, got {type(value).__name__}"


OutputSpec = Array | Compressed | Ragged | Json | Mcap | Blob
