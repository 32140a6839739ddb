"""The remote as a store of its own (issue 28): the local object store and a remote cache share one
small interface, one ``transfer(src, dst, refs)`` pushes and pulls, ``put`` hashes what enters
either, and reading through is a tiered store composed of the two (the local store never touches
the network)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vln3d.errors import CorruptObjectError
from vln3d.store.objects import ObjectStore, digest_bytes
from vln3d.store.records import RecordStore
from vln3d.store.remote_cache import RemoteCache, object_rel
from vln3d.store.tiered import TieredObjects
from vln3d.store.transfer import Direction, Records, Store, TransferReport, transfer, transfer_records


def _stores(tmp_path: Path) -> tuple[ObjectStore, RemoteCache, list[tuple[str, str]]]:
    local = ObjectStore(tmp_path / "a")
    refs = [(local.put_bytes(f"object {i}".encode(), "bin"), "bin") for i in range(5)]
    return local, RemoteCache.at(str(tmp_path / "remote")), refs


def test_both_stores_are_the_same_kind_of_thing(tmp_path: Path) -> None:
    local, remote, _ = _stores(tmp_path)
    for s in (local, remote):
        assert isinstance(s, Store)
    for r in (RecordStore(tmp_path / "a"), remote):
        assert isinstance(r, Records)
    assert local.local and not remote.local


def test_one_transfer_pushes_and_pulls(tmp_path: Path) -> None:
    local, remote, refs = _stores(tmp_path)
    pushed, bad = transfer(local, remote, refs, progress=False)
    assert pushed.direction is Direction.PUSH and (pushed.sent, pushed.there, bad) == (5, 0, set())
    other = ObjectStore(tmp_path / "b")
    pulled, bad = transfer(remote, other, refs, progress=False)
    assert pulled.direction is Direction.PULL and (pulled.sent, bad) == (5, set())
    assert all(other.check(*r) for r in refs)
    again, _ = transfer(remote, other, refs, progress=False)  # resumes: nothing twice
    assert (again.sent, again.there) == (0, 5)


def test_put_hashes_what_enters_either_store(tmp_path: Path) -> None:
    local, remote, refs = _stores(tmp_path)
    transfer(local, remote, refs, progress=False)
    damaged = tmp_path / "remote" / object_rel(*refs[0])
    damaged.chmod(0o644)
    damaged.write_bytes(b"not object 0")
    other = ObjectStore(tmp_path / "b")
    rep, bad = transfer(remote, other, refs, progress=False)
    assert bad == {refs[0]} and "corrupt or truncated" in rep.failed[0] and not other.has(*refs[0])
    fake = tmp_path / "fake.bin"
    fake.write_bytes(b"something else")
    never = (digest_bytes(b"object 9"), "bin")
    with pytest.raises(CorruptObjectError, match="hashes to"):
        other.put(*never, fake)
    assert not other.has(*never) and not list(other.tmp.iterdir())


def test_records_move_the_same_way(tmp_path: Path) -> None:
    _, remote, _ = _stores(tmp_path)
    records = RecordStore(tmp_path / "a")
    rec = {"key": "sha256:" + "ab" * 32, "stage": "s", "partition": "*", "outputs": {}}
    records.write(rec)
    rep = TransferReport(Direction.PUSH, remote.where)
    transfer_records(records, remote, [rec["key"]], rep)
    assert rep.records_sent == 1 and remote.read_record(rec["key"]) == rec
    back = RecordStore(tmp_path / "b")
    transfer_records(remote, back, [rec["key"]], rep)
    assert back.read(rec["key"]) == rec and (tmp_path / "a" / "runs").exists()


def test_reading_through_is_a_tiered_store(tmp_path: Path) -> None:
    local, remote, refs = _stores(tmp_path)
    transfer(local, remote, refs, progress=False)
    plain = ObjectStore(tmp_path / "b")
    assert not plain.reachable(*refs[0]) and not hasattr(plain, "remote")  # the local store knows no remote
    with pytest.raises(CorruptObjectError, match="missing"):
        plain.check(*refs[0])
    tiered = TieredObjects(tmp_path / "b", remote)
    assert tiered.reachable(*refs[0]) and not tiered.has(*refs[0])
    assert tiered.check(*refs[0]).read_bytes() == b"object 0" and plain.has(*refs[0])  # copied in, hashed
