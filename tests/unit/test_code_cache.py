"""The code-digest cache (store/cache/code.json): one per engine, the same digests as parsing,
keyed by the texts; no process-wide state (two engines' caches are their own)."""

from pathlib import Path

from vln3d.pipeline import code
from vln3d.pipeline.code import CodeDigests
from vln3d.stages import CODE_ROOTS, default_pipeline


def _digests(cd: CodeDigests) -> dict[str, str]:
    return {s.name: cd.of(s) for s in default_pipeline().stages}


def _parsed() -> dict[str, str]:
    return {s.name: s.code_digest for s in default_pipeline().stages}


def test_cached_digests_are_the_parsed_ones(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "code.json"
    first = CodeDigests(path)
    first.save(list(default_pipeline().stages))
    parsed = _parsed()
    assert path.is_file() and _digests(first) == parsed
    calls = []
    monkeypatch.setattr(code, "stripped", lambda text: calls.append(1) or b"")  # would change every digest
    monkeypatch.setattr(code, "_parsed_imports", lambda text, roots: calls.append(1) or ())
    assert _digests(CodeDigests(path)) == parsed and calls == []  # nothing parsed, nothing stripped


def test_an_edited_module_is_parsed_again(tmp_path: Path, monkeypatch) -> None:
    parsed = _parsed()
    CodeDigests(tmp_path / "code.json").save(list(default_pipeline().stages))
    real = code.source
    monkeypatch.setattr(code, "source", lambda m: (real(m) or "") + "\nX = 1\n" if m == "vln3d.stages.voxelize"
                        else real(m))
    now = _digests(CodeDigests(tmp_path / "code.json"))
    assert now["voxelize"] != parsed["voxelize"] and now["cameras"] == parsed["cameras"]


def test_each_engine_has_its_own_cache(tmp_path: Path) -> None:
    a, b = CodeDigests(tmp_path / "a.json"), CodeDigests(tmp_path / "b.json")
    _digests(a)
    assert a.digests and not b.digests and not b.imports  # nothing learned by one is seen by another
    a.save()
    assert (tmp_path / "a.json").is_file() and not (tmp_path / "b.json").exists()


def test_an_unreadable_cache_is_ignored(tmp_path: Path) -> None:
    (tmp_path / "code.json").write_text("{not json")
    assert not CodeDigests(tmp_path / "code.json").digests
    assert not CodeDigests(tmp_path / "missing.json").digests
    (tmp_path / "old.json").write_text('{"schema": 1, "imports": {}, "digests": {"k": "sha256:0"}}')
    assert not CodeDigests(tmp_path / "old.json").digests  # another schema: parsed again


def test_the_engine_names_no_package_of_the_project() -> None:
    src = (Path(code.__file__)).read_text()
    assert "vln3d.data" not in src and "CODE_FLOORS" not in src
    assert all(s.code_roots == CODE_ROOTS for s in default_pipeline().stages)


def test_the_cache_is_a_hint_never_what_a_run_records(make_engine, tmp_path: Path, monkeypatch) -> None:
    """A planted cache (here, the user's own: another user's store cannot hold it) may mislead
    status, but a run records the digest of the code it imports, and re-records only with that."""
    import json

    from vln3d.pipeline import run

    monkeypatch.setenv("VLN3D_CACHE_DIR", str(tmp_path / "cache"))
    eng = make_engine()
    assert eng.code_cache.parent == tmp_path / "cache" and eng.store_root not in eng.code_cache.parents
    assert run(eng, progress=False).ok
    true = {s.name: s.code_digest for s in eng.pipeline.stages}
    doc = json.loads(eng.code_cache.read_text())
    fake = "sha256:" + "9" * 64
    eng.code_cache.write_text(json.dumps({**doc, "digests": {k: fake for k in doc["digests"]}}))
    poisoned = make_engine()
    assert poisoned.code.of(poisoned.pipeline.stages[0]) == fake  # status would believe it
    assert run(poisoned, force=True, progress=False).ok
    assert {r["stage"]: r["code"] for r in poisoned.records.iter_records()} == true  # the run does not
