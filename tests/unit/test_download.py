"""`pipeline download r2r`: the pinned table, checksums and layout, on local files (no network)."""

from __future__ import annotations

import hashlib
import shutil
import urllib.error
from pathlib import Path

import pytest

from realdata import SAMPLE_ROOT, full_root
from vln3d.cli import main
from vln3d.data.download import PublicFile, by_hand, check, download, pinned_files


def test_the_shipped_table_pins_every_public_file() -> None:
    files = pinned_files()
    paths = [f.path for f in files]
    assert len(files) == 95 and len(set(paths)) == 95
    assert {p for p in paths if p.startswith("r2r/")} == {f"r2r/R2R_{s}.json" for s in
                                                           ("train", "val_seen", "val_unseen", "test")}
    assert sum(p.endswith("_connectivity.json") for p in paths) == 90 and "connectivity/scans.txt" in paths
    assert all(f.url.startswith("https://") and len(f.sha256) == 64 for f in files)


def test_the_committed_sample_graphs_are_byte_copies_of_the_pinned_ones() -> None:
    pins = {f.path: f for f in pinned_files()}
    graphs = sorted((SAMPLE_ROOT / "connectivity").glob("*_connectivity.json"))
    assert len(graphs) == 4
    for g in graphs:
        pin = pins[f"connectivity/{g.name}"]
        assert hashlib.sha256(g.read_bytes()).hexdigest() == pin.sha256 and g.stat().st_size == pin.bytes


def test_the_full_shared_copies_match_every_pin(tmp_path: Path) -> None:
    root = full_root("r2r")  # skips without the full data
    out = tmp_path / "pub"
    shutil.copytree(root, out / "r2r")
    shutil.copytree(root.parent / "matterport" / "connectivity", out / "connectivity")
    assert check(out, pinned_files()) == []
    assert main(["download", "r2r", "--out", str(out), "--check"]) == 0


def _table(tmp_path: Path) -> tuple[list[PublicFile], dict[str, bytes]]:
    blobs = {"https://a.example/r2r/R2R_x.json": b'[{"scan": "s"}]', "https://a.example/g.json": b"{}",
             "https://b.example/scans.txt": b"s\n"}
    paths = ["r2r/R2R_x.json", "connectivity/g.json", "connectivity/scans.txt"]
    files = [PublicFile(p, hashlib.sha256(b).hexdigest(), len(b), u) for p, (u, b) in zip(paths, blobs.items(),
                                                                                         strict=True)]
    return files, blobs


def test_download_fetches_checks_and_keeps_what_is_there(tmp_path: Path) -> None:
    files, blobs = _table(tmp_path)
    calls: list[str] = []

    def fetch(url: str) -> bytes:
        calls.append(url)
        return blobs[url]

    rep = download(tmp_path / "out", files, fetch, progress=False)
    assert rep.ok and len(rep.fetched) == 3 and (tmp_path / "out" / "r2r" / "R2R_x.json").read_bytes() == blobs[
        "https://a.example/r2r/R2R_x.json"]
    calls.clear()
    rep = download(tmp_path / "out", files, fetch, progress=False)
    assert rep.ok and len(rep.kept) == 3 and calls == []  # nothing fetched twice
    assert check(tmp_path / "out", files) == []
    (tmp_path / "out" / "connectivity" / "g.json").write_bytes(b"{ }")  # edited by hand
    assert [p for p, _ in check(tmp_path / "out", files)] == ["connectivity/g.json"]
    rep = download(tmp_path / "out", files, fetch, progress=False)
    assert rep.fetched == ["connectivity/g.json"] and check(tmp_path / "out", files) == []


def test_a_wrong_file_is_never_kept(tmp_path: Path) -> None:
    files, blobs = _table(tmp_path)
    rep = download(tmp_path / "out", files, lambda url: blobs[url] + b"!", progress=False)
    assert not rep.ok and len(rep.failed) == 3
    assert "pinned sha256:" in rep.failed[0][1] and "not kept" in rep.failed[0][1]
    assert not any(p.is_file() for p in (tmp_path / "out").rglob("*"))  # no file, no .part


def test_no_network_says_what_to_fetch_by_hand_and_where(tmp_path: Path) -> None:
    files, _ = _table(tmp_path)
    calls: list[str] = []

    def offline(url: str) -> bytes:
        calls.append(url)
        raise urllib.error.URLError("Name or service not known")

    rep = download(tmp_path / "out", files, offline, progress=False)
    assert [p for p, _ in rep.failed] == [f.path for f in files]
    assert calls == ["https://a.example/r2r/R2R_x.json", "https://b.example/scans.txt"]  # one try per host
    assert "not tried: a.example did not answer" in rep.failed[1][1]
    msg = by_hand(tmp_path / "out", rep.failed, files)
    assert "https://a.example/g.json" in msg and str(tmp_path / "out" / "connectivity" / "g.json") in msg
    assert "--check" in msg


def test_cli_check_names_what_is_missing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["download", "r2r", "--out", str(tmp_path), "--check"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}/r2r/R2R_train.json: missing" in err and "95 of 95 files" in err


def test_an_out_that_cannot_be_written_is_a_failure_naming_it(tmp_path: Path) -> None:
    files, blobs = _table(tmp_path)
    out = tmp_path / "a-file"
    out.write_text("not a folder")
    rep = download(out, files, lambda url: blobs[url], progress=False)
    assert not rep.ok and len(rep.failed) == 3
    assert all(why.startswith(f"cannot write {out}/") for _, why in rep.failed)
    assert out.read_text() == "not a folder"
