"""The code-digest cache (store/cache/code.json): the same digests as parsing, keyed by the texts."""

from vln3d.pipeline import code


def _fresh() -> None:
    code._KNOWN["imports"].clear()
    code._KNOWN["digests"].clear()
    code._imports.cache_clear()


def _digests() -> dict[str, str]:
    from vln3d.stages import default_pipeline

    pipe = default_pipeline()
    return {s.name: code.code_digest(s.fn, s.code) for s in pipe.stages}


def test_cached_digests_are_the_parsed_ones(tmp_path, monkeypatch):
    _fresh()
    parsed = _digests()
    path = tmp_path / "code.json"
    code.save_known(path)
    assert path.is_file()
    _fresh()
    code.load_known(path)
    calls = []
    monkeypatch.setattr(code, "stripped", lambda text: calls.append(1) or b"")  # would change every digest
    monkeypatch.setattr(code, "_parsed_imports", lambda text: calls.append(1) or ())
    assert _digests() == parsed and calls == []  # nothing parsed, nothing stripped


def test_an_edited_module_is_parsed_again(tmp_path, monkeypatch):
    _fresh()
    parsed = _digests()
    code.save_known(tmp_path / "code.json")
    _fresh()
    code.load_known(tmp_path / "code.json")
    real = code.source
    monkeypatch.setattr(code, "source", lambda m: (real(m) or "") + "\nX = 1\n" if m == "vln3d.stages.voxelize"
                        else real(m))
    now = _digests()
    assert now["voxelize"] != parsed["voxelize"] and now["cameras"] == parsed["cameras"]
    _fresh()


def test_an_unreadable_cache_is_ignored(tmp_path):
    (tmp_path / "code.json").write_text("{not json")
    code.load_known(tmp_path / "code.json")
    code.load_known(tmp_path / "missing.json")
