import os
import stat

import numpy as np
import pytest

from vln3d.errors import CorruptObjectError
from vln3d.pipeline import Array, Blob, Json, Mcap, McapLog, Ragged, RaggedValue, Schema
from vln3d.store import ObjectStore, digest_bytes
from vln3d.store.codecs import load_artifact, save_output
from vln3d.store.maintenance import gc, verify
from vln3d.store.mcap_io import read_messages, summarize_mcap


def flip_byte(path, offset=-1):
    os.chmod(path, 0o644)
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_put_bytes_is_content_addressed_read_only_and_idempotent(tmp_path):
    store = ObjectStore(tmp_path)
    d1 = store.put_bytes(b"hello", "bin")
    d2 = store.put_bytes(b"hello", "bin")
    assert d1 == d2 == digest_bytes(b"hello")
    path = store.path(d1, "bin")
    assert path.read_bytes() == b"hello"
    assert not os.stat(path).st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)
    assert list(store.tmp.iterdir()) == []  # staging cleaned
    assert store.find(d1) == path


def test_failed_write_publishes_nothing(tmp_path):
    store = ObjectStore(tmp_path)
    with pytest.raises(RuntimeError), store.writer("bin") as w:
        w.write(b"partial")
        raise RuntimeError("crash mid-write")
    assert list(store.iter_objects()) == []
    assert list(store.tmp.iterdir()) == []


def test_array_roundtrip_is_a_read_only_memmap(tmp_path):
    store = ObjectStore(tmp_path)
    arr = np.arange(12, dtype=np.int16).reshape(4, 3)
    meta = save_output(store, Array(np.int16, ndim=2), arr, {})
    assert meta["dtype"] == "<i2" and meta["shape"] == [4, 3] and meta["bytes"] > arr.nbytes
    fresh = ObjectStore(tmp_path)  # a new process would not have verified it yet
    back = load_artifact(fresh, meta)
    assert isinstance(back, np.memmap)
    np.testing.assert_array_equal(back, arr)
    with pytest.raises(ValueError):
        back[0, 0] = 1
    empty = save_output(store, Array(np.float32, ndim=2), np.zeros((0, 3), np.float32), {})
    assert load_artifact(fresh, empty).shape == (0, 3)


def test_ragged_roundtrip(tmp_path):
    store = ObjectStore(tmp_path)
    rows = [np.arange(3, dtype=np.float32), np.zeros(0, np.float32), np.ones(2, np.float32)]
    value = RaggedValue.from_rows(rows, np.float32)
    spec = Ragged(np.float32)
    assert spec.problem(value) is None
    back = load_artifact(store, save_output(store, spec, value, {}))
    assert len(back) == 3
    for a, b in zip(rows, [back[0], back[1], back[2]], strict=True):
        np.testing.assert_array_equal(a, b)
    bad = RaggedValue(np.zeros(3, np.float32), np.array([0, 5], np.int64))
    assert "offsets" in spec.problem(bad)


def test_output_problems_are_described():
    assert "dtype float64, declared float32" in Array(np.float32).problem(np.zeros(2))
    assert "2 dimensions, declared 1" in Array(np.float32, ndim=1).problem(np.zeros((2, 2), np.float32))
    assert "shape" in Array(np.float32, shape=(None, 3)).problem(np.zeros((2, 2), np.float32))
    assert Array(np.float32, shape=(None, 3)).problem(np.zeros((5, 3), np.float32)) is None
    assert "numpy array" in Array(np.float32).problem([1, 2])
    assert "JSON" in Json().problem({"a": object()})
    assert "bytes" in Blob("png").problem("text")
    assert "McapLog" in Mcap().problem({})


def test_mcap_has_schemas_topics_and_provenance(tmp_path):
    store = ObjectStore(tmp_path)
    log = McapLog()
    schema = Schema("test.Msg", {"type": "object", "properties": {"i": {"type": "integer"}}})
    for i in range(3):
        log.add("/a", schema, {"i": i}, i)
    log.add("/b", schema, {"i": 9}, 10)
    meta = save_output(store, Mcap(), log, {"stage": "demo", "partition": "s/v"})
    assert meta["topics"] == {"/a": 3, "/b": 1}
    path = load_artifact(store, meta)
    info = summarize_mcap(path)
    assert info["topics"]["/a"] == {"messages": 3, "schema": "test.Msg"}
    assert info["metadata"]["provenance"] == {"partition": "s/v", "stage": "demo"}
    assert [m[2]["i"] for m in read_messages(path, "/a")] == [0, 1, 2]
    again = save_output(store, Mcap(), log, {"stage": "demo", "partition": "s/v"})
    assert again["digest"] == meta["digest"]  # deterministic bytes


def test_flipped_byte_is_found_by_verify_and_fails_reads(tmp_path):
    store = ObjectStore(tmp_path)
    meta = save_output(store, Array(np.float32, ndim=1), np.arange(100, dtype=np.float32), {})
    assert verify(tmp_path).ok
    flip_byte(store.path(meta["digest"], "npy"), offset=-5)
    with pytest.raises(CorruptObjectError, match="corrupt"):
        load_artifact(ObjectStore(tmp_path), meta)
    rep = verify(tmp_path)
    assert not rep.ok and len(rep.corrupt) == 1 and meta["digest"] in rep.corrupt[0]
    # set aside, out of the store's sight: the unit that made it is MISSING and is recomputed
    assert not store.path(meta["digest"], "npy").exists()
    assert (tmp_path / "corrupt" / (meta["digest"][7:] + ".npy")).exists()
    with pytest.raises(CorruptObjectError, match="missing"):
        load_artifact(ObjectStore(tmp_path), meta)
    assert verify(tmp_path).ok


def test_gc_removes_only_unreferenced_objects(tmp_path):
    from vln3d.store import RecordStore

    store = ObjectStore(tmp_path)
    orphan = store.put_bytes(b"orphan", "bin")
    kept = save_output(store, Array(np.float32, ndim=1), np.arange(4, dtype=np.float32), {})
    RecordStore(tmp_path).write({"key": "sha256:" + "1" * 64, "stage": "s", "partition": "*",
                                 "outputs": {"x": kept}})
    rep = gc(tmp_path, dry=True)
    assert rep.removed == [orphan] and store.find(orphan) is not None
    rep = gc(tmp_path)
    assert rep.removed == [orphan] and store.find(orphan) is None
    assert store.find(kept["digest"]) is not None  # what a record references stays
    np.testing.assert_array_equal(load_artifact(store, kept), np.arange(4, dtype=np.float32))
