from dataclasses import dataclass

import pytest

from vln3d.config import build, load_config
from vln3d.errors import ConfigError


@dataclass(frozen=True)
class P:
    n: int = 1
    x: float = 0.5
    name: str = "a"
    flag: bool = False
    sizes: tuple[int, ...] = (1, 2)
    opt: int | None = None


def test_build_coerces_and_freezes():
    p = build(P, {"n": 3, "x": 2, "sizes": [4, 5], "opt": None}, "f.yaml: s")
    assert p == P(n=3, x=2.0, sizes=(4, 5))
    assert isinstance(p.x, float)


@pytest.mark.parametrize("values, words", [
    ({"nn": 1}, ["f.yaml: s", "unknown key 'nn'"]),
    ({"n": "3"}, ["f.yaml: s.n", "expected an integer"]),
    ({"n": True}, ["s.n", "integer"]),
    ({"flag": 1}, ["s.flag", "true/false"]),
    ({"sizes": [1, "a"]}, ["s.sizes[1]"]),
    ({"name": 3}, ["s.name", "string"]),
])
def test_bad_values_name_file_and_key(values, words):
    with pytest.raises(ConfigError) as e:
        build(P, values, "f.yaml: s")
    for w in words:
        assert w in str(e.value)


def test_yaml_base_inheritance_and_toml(tmp_path):
    (tmp_path / "base.yaml").write_text("run:\n  jobs: 2\ngen:\n  n: 4\n  seed: 1\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ngen:\n  seed: 7\n")
    cfg = load_config(tmp_path / "child.yaml")
    assert cfg.run.jobs == 2
    assert cfg.sections["gen"] == {"n": 4, "seed": 7}
    (tmp_path / "c.toml").write_text("[run]\njobs = 3\n[gen]\nn = 5\n")
    cfg = load_config(tmp_path / "c.toml")
    assert cfg.run.jobs == 3 and cfg.sections["gen"] == {"n": 5}


def test_malformed_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("gen: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml"):
        load_config(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="top level"):
        load_config(bad)
    with pytest.raises(ConfigError, match=r"missing\.yaml"):
        load_config(tmp_path / "missing.yaml")


def test_unknown_section_and_stage_key_are_errors(tmp_path, make_engine):
    from vln3d.config import Config, RunOptions
    from vln3d.pipeline import Engine, load_pipeline

    pipe = load_pipeline("engine_stages:PIPELINE")
    cfg = Config(RunOptions(), {"voxelise": {}}, source="my.yaml")
    with pytest.raises(ConfigError, match=r"my.yaml: unknown section 'voxelise'"):
        Engine.from_config(cfg, pipeline=pipe)
    cfg = Config(RunOptions(), {"gen": {"seeed": 1}}, source="my.yaml")
    with pytest.raises(ConfigError, match=r"my.yaml: gen: unknown key 'seeed'"):
        Engine.from_config(cfg, pipeline=pipe)


def test_base_merges_nested_sections_key_by_key(tmp_path):
    from vln3d.config import load_config

    (tmp_path / "base.yaml").write_text("dataset:\n  synthetic:\n    scans: 10\n    width: 160\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ndataset:\n  synthetic:\n    episodes_per_scan: 96\n")
    synth = load_config(tmp_path / "child.yaml").sections["dataset"]["synthetic"]
    assert synth == {"scans": 10, "width": 160, "episodes_per_scan": 96}


def test_base_is_relative_to_the_config_folder_never_absolute_and_never_a_cycle(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.yaml").write_text("gen:\n  seed: 3\n")
    (tmp_path / "sub" / "child.yaml").write_text("base: ../base.yaml\n")
    monkeypatch.chdir(tmp_path / "sub")  # resolved against the file's folder, not the working directory
    assert load_config(str(tmp_path / "sub" / "child.yaml")).sections["gen"]["seed"] == 3
    (tmp_path / "abs.yaml").write_text(f"base: {tmp_path / 'base.yaml'}\n")
    with pytest.raises(ConfigError, match="is an absolute path; name the file relative to"):
        load_config(str(tmp_path / "abs.yaml"))
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="'base' makes a cycle"):
        load_config(str(tmp_path / "a.yaml"))


def test_set_run_options_on_a_config_with_resources(tmp_path):
    from vln3d.config import apply_overrides

    (tmp_path / "ray.yaml").write_text("run:\n  executor: ray\n  resources:\n    encode: {num_gpus: 0.5}\n")
    base = load_config(str(tmp_path / "ray.yaml"))
    got = apply_overrides(base, ["run.jobs=2"])  # failed: "expected a mapping, got StageResources"
    assert got.run.jobs == 2 and got.run.resources["encode"].num_gpus == 0.5
    got = apply_overrides(base, ["run.resources.encode.num_gpus=1", "run.resources.pretrain.num_cpus=4"])
    assert got.run.resources["encode"].num_gpus == 1.0  # was: run.resources silently set to 1
    assert got.run.resources["pretrain"].num_cpus == 4.0 and got.run.executor == "ray"
    with pytest.raises(ConfigError, match="resources"):
        apply_overrides(base, ["run.resources=1"])
    with pytest.raises(ConfigError, match=r"run.jobs is a value \(1\), not a section"):
        apply_overrides(base, ["run.jobs.x=1"])  # was: TypeError 'int' object is not iterable
