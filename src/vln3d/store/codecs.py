"""One codec per artifact kind: how a declared output is stored, read back, referenced, described.

A codec turns a stage's value into published objects plus a small JSON description (kind,
digest, dtype, shape, bytes) kept in run records and manifests, and turns that description back
into a lazy, read-only value. Every read hashes the object once per process, so a flipped byte
fails loudly instead of returning wrong data. Codecs are found by ``kind`` (:data:`CODECS`):
adding a kind is one declaration in :mod:`vln3d.formats.outputs` and one codec here.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import orjson

from vln3d.errors import CorruptObjectError
from vln3d.formats.outputs import OutputSpec, RaggedValue
from vln3d.store.mcap_io import summarize_mcap, write_mcap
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
    except ValueError:  # zero-size arrays cannot be memory-mapped (and objects cannot be read unpickled)
        return _plain_npy(path, lambda: np.load(path, allow_pickle=False))


def _plain_npy(where: object, load: Callable[[], np.ndarray]) -> np.ndarray:
    """``load()``, or a CorruptObjectError naming ``where`` when it holds no plain array (a
    pickled object array is never unpickled)."""
    try:
        return load()
    except ValueError as e:
        raise CorruptObjectError(f"object {where} is not a plain .npy array ({e}); it is never unpickled: "
                                 "`pipeline verify`, then rerun the stage that made it with --force") from None


def array_stats(arr: np.ndarray) -> dict[str, Any]:
    """dtype, shape and, for numbers, min / max / mean / nonzero (``pipeline inspect``)."""
    info: dict[str, Any] = {"dtype": arr.dtype.name, "shape": list(arr.shape)}
    if arr.size and arr.dtype.kind in "biuf":
        a = np.asarray(arr)
        info.update(min=float(a.min()), max=float(a.max()), mean=float(a.mean(dtype=np.float64)),
                    nonzero=int(np.count_nonzero(a)))
    return info


class Codec:
    """Store, load, reference and describe one kind; the default is one object of ``ext``."""

    kind: ClassVar[str]
    ext: ClassVar[str] = "bin"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        raise NotImplementedError

    def load(self, store: ObjectStore, meta: Meta) -> Any:
        return store.check(meta["digest"], self._ext(meta))

    def refs(self, meta: Meta) -> list[tuple[str, str]]:
        """The (digest, ext) of every object the description points at."""
        return [(meta["digest"], self._ext(meta))]

    def stats(self, value: Any) -> dict[str, Any]:
        """What ``pipeline inspect`` shows of a loaded value besides kind, digest and bytes."""
        return {}

    def _ext(self, meta: Meta) -> str:
        return self.ext


class ArrayCodec(Codec):
    kind, ext = "array", "npy"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        return {"kind": self.kind, **_save_npy(store, value)}

    def load(self, store: ObjectStore, meta: Meta) -> Any:
        return _load_npy(store, meta["digest"])

    def stats(self, value: Any) -> dict[str, Any]:
        return array_stats(value)


class CompressedCodec(Codec):
    """A zstd-compressed .npy (label maps): lossless and compact, read back whole."""

    kind, ext = "compressed", "npy.zst"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        import zstandard

        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.ascontiguousarray(value), allow_pickle=False)
        data = zstandard.ZstdCompressor(level=spec.level).compress(buf.getvalue())
        return {"kind": self.kind, "digest": store.put_bytes(data, self.ext), "dtype": value.dtype.str,
                "shape": list(value.shape), "bytes": len(data)}

    def load(self, store: ObjectStore, meta: Meta) -> Any:
        import zstandard

        raw = zstandard.ZstdDecompressor().decompress(store.check(meta["digest"], self.ext).read_bytes())
        return _plain_npy(meta["digest"], lambda: np.load(io.BytesIO(raw), allow_pickle=False))

    def stats(self, value: Any) -> dict[str, Any]:
        return array_stats(value)


class RaggedCodec(Codec):
    """Two .npy objects, values and offsets; the description's digest names the pair."""

    kind = "ragged"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        vals = _save_npy(store, value.values)
        offs = _save_npy(store, value.offsets)
        digest = digest_bytes(orjson.dumps([vals["digest"], offs["digest"]]))
        return {
            "kind": self.kind, "digest": digest, "dtype": vals["dtype"], "shape": vals["shape"],
            "rows": len(value), "bytes": vals["bytes"] + offs["bytes"],
            "values": vals["digest"], "offsets": offs["digest"],
        }

    def load(self, store: ObjectStore, meta: Meta) -> Any:
        return RaggedValue(_load_npy(store, meta["values"]), _load_npy(store, meta["offsets"]))

    def refs(self, meta: Meta) -> list[tuple[str, str]]:
        return [(meta["values"], "npy"), (meta["offsets"], "npy")]

    def stats(self, value: Any) -> dict[str, Any]:
        return {"rows": len(value), "values": array_stats(value.values)}


class JsonCodec(Codec):
    """Canonical JSON (sorted keys, indented)."""

    kind, ext = "json", "json"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        data = orjson.dumps(value, option=orjson.OPT_SORT_KEYS | orjson.OPT_INDENT_2)
        return {"kind": self.kind, "digest": store.put_bytes(data, self.ext), "bytes": len(data)}

    def load(self, store: ObjectStore, meta: Meta) -> Any:
        return orjson.loads(store.check(meta["digest"], self.ext).read_bytes())

    def stats(self, value: Any) -> dict[str, Any]:
        return {"content": value}


class McapCodec(Codec):
    """An MCAP file with the unit's provenance record; read back as a path."""

    kind, ext = "mcap", "mcap"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        tmp = store.new_tmp_path(self.ext)
        write_mcap(value, tmp, provenance)
        size = tmp.stat().st_size
        digest = store.put_file(tmp, self.ext)
        return {"kind": self.kind, "digest": digest, "bytes": size, "topics": value.topic_counts()}

    def stats(self, value: Any) -> dict[str, Any]:
        return summarize_mcap(Path(value))


class BlobCodec(Codec):
    """Opaque bytes with the declared extension (safetensors, png); read back as a path."""

    kind = "blob"

    def save(self, store: ObjectStore, spec: Any, value: Any, provenance: dict[str, str]) -> Meta:
        return {"kind": self.kind, "digest": store.put_bytes(value, spec.ext), "bytes": len(value), "ext": spec.ext}

    def _ext(self, meta: Meta) -> str:
        return meta.get("ext", "bin")


CODECS: dict[str, Codec] = {c.kind: c for c in (ArrayCodec(), CompressedCodec(), RaggedCodec(), JsonCodec(),
                                                McapCodec(), BlobCodec())}


def codec(kind: str) -> Codec:
    """The codec of an output kind (a record or manifest naming an unknown kind is damaged)."""
    try:
        return CODECS[kind]
    except KeyError:
        raise ValueError(f"unknown artifact kind {kind!r} (known: {', '.join(CODECS)})") from None


def save_output(store: ObjectStore, spec: OutputSpec, value: Any, provenance: dict[str, str]) -> Meta:
    """Publish one declared output; returns its description."""
    return codec(spec.kind).save(store, spec, value, provenance)


def materialize(spec: OutputSpec, value: Any, provenance: dict[str, str]) -> Any:
    """What :func:`load_artifact` would give for a value that is not stored (a transient output
    recomputed for ``pipeline inspect``): arrays and JSON as they are; an MCAP log or a blob, read
    back as a path, written to a new temporary file."""
    if spec.kind not in ("mcap", "blob"):
        return value
    fd, name = tempfile.mkstemp(prefix="vln3d-recomputed-", suffix="." + (spec.ext if spec.kind == "blob" else "mcap"))
    os.close(fd)
    if spec.kind == "mcap":
        write_mcap(value, Path(name), provenance)
    else:
        Path(name).write_bytes(value)
    return Path(name)


def load_artifact(store: ObjectStore, meta: Meta) -> Any:
    """Read back one output from its description (memmaps for arrays), verifying its bytes."""
    return codec(meta["kind"]).load(store, meta)


def object_refs(meta: Meta) -> list[tuple[str, str]]:
    """The (digest, ext) of every object an output description points at."""
    return codec(meta["kind"]).refs(meta)


def output_stats(meta: Meta, value: Any) -> dict[str, Any]:
    """What ``pipeline inspect`` shows of one loaded output."""
    return codec(meta["kind"]).stats(value)


def unstored(rec: dict[str, Any]) -> tuple[str, ...]:
    """The outputs a run record names but did not publish: transient ones, recomputed on demand."""
    return tuple(rec.get("transient", ()))


def published_refs(rec: dict[str, Any]) -> list[tuple[str, str]]:
    """The (digest, ext) of every object a run record's published outputs point at."""
    skip = unstored(rec)
    return [r for name, meta in rec["outputs"].items() if name not in skip for r in object_refs(meta)]


def missing_objects(objects: ObjectStore, rec: dict[str, Any]) -> list[str]:
    """The published outputs of a run record whose objects are not in the store nor on its remote
    (by name; empty when whole). Transient outputs were never published, so they are never missing."""
    skip = unstored(rec)
    return [name for name, meta in rec["outputs"].items()
            if name not in skip and not all(objects.reachable(d, ext) for d, ext in object_refs(meta))]


def describe_object(store: ObjectStore, path: Path) -> dict[str, Any]:
    """A short description of one stored object file for ``pipeline inspect sha256:...``."""
    info: dict[str, Any] = {"path": str(path), "bytes": path.stat().st_size}
    if path.suffix == ".npy":
        arr = _plain_npy(path, lambda: np.load(path, mmap_mode="r", allow_pickle=False)) if path.stat().st_size \
            else None
        if arr is not None:
            info.update(dtype=arr.dtype.name, shape=list(arr.shape))
    elif path.suffix == ".mcap":
        info.update(summarize_mcap(path))
    return info
