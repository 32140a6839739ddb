"""Values stated once: the grid and the class count come from voxelize; a Group wires several
outputs as one argument without changing a key; a nested config section keeps its stage's defaults."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vln3d.config import Config, RunOptions, apply_overrides, load_config
from vln3d.errors import ConfigError, DagError
from vln3d.pipeline import Array, Dataset, Engine, Group, Json, Partition, Pipeline, Stage, run
from vln3d.pipeline.plan import Planner

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
COPIES = ("sample_queries.num_classes", "pretrain.augmentation.num_classes", "pretrain.encoder.in_channels",
          "pretrain.head.num_classes")


def _engine(*settings: str, path: Path | None = CONFIGS / "default.yaml") -> Engine:
    return Engine.from_config(apply_overrides(load_config(path), list(settings)))


def test_the_default_config_states_the_grid_and_the_class_count_once() -> None:
    text = (CONFIGS / "default.yaml").read_text()
    assert text.count("num_classes") == 1 and "grid:" not in text and "in_channels" not in text


def test_the_stages_after_voxelize_take_its_grid_and_class_count() -> None:
    eng = _engine("voxelize.half_extent_z=2.0", "voxelize.half_extent_xy=4.0", "voxelize.num_classes=40")
    pre = eng.params["pretrain"]
    assert pre.encoder.grid == (64, 64, 16)
    assert pre.encoder.in_channels == pre.head.num_classes == pre.augmentation.num_classes == 40
    assert eng.params["sample_queries"].num_classes == 40
    assert pre.encoder.widths == (16, 32, 64, 64, 128)  # the rest of pretrain's encoder is kept


def test_writing_the_copies_out_gives_the_same_keys_as_leaving_them_to_voxelize() -> None:
    """Caches made when every config carried the copies stay valid."""
    derived = _engine()
    written = _engine("pretrain.encoder.grid=[128,128,32]", *(f"{k}=150" for k in COPIES))
    assert written.params == derived.params and written.params_digests == derived.params_digests
    assert _engine(path=None).params_digests == derived.params_digests


@pytest.mark.parametrize("setting, key", [("pretrain.encoder.grid=[128,128,16]", "pretrain.encoder.grid"),
                                          *((f"{k}=151", k) for k in COPIES)])
def test_a_copy_that_disagrees_with_voxelize_is_a_config_error(setting: str, key: str) -> None:
    with pytest.raises(ConfigError, match="inconsistent config") as e:
        _engine(setting)
    assert key in str(e.value) and "voxelize" in str(e.value)


def test_an_invalid_voxelize_is_named_where_a_value_is_derived_from_it() -> None:
    with pytest.raises(ConfigError, match=r"pretrain.encoder.grid \(derived\): voxelize"):
        _engine("voxelize.voxel_xy=0.3")


def test_a_nested_section_starts_from_its_stages_default_not_the_bare_class() -> None:
    eng = _engine("pretrain.encoder.out_xy=2", "pretrain.head.heads=8", path=None)
    pre = eng.params["pretrain"]
    assert pre.encoder.out_xy == 2 and pre.encoder.widths == (16, 32, 64, 64, 128)
    assert pre.head.heads == 8 and pre.head.hidden == 256  # pretrain's head default, not HeadConfig()'s 512


# --- Group: several outputs of one stage as one argument ---------------------------------------

@dataclass(frozen=True)
class _P:
    pass


def _make(p: _P, partition: Partition) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(partition.seed(0))
    return {"a": rng.standard_normal(3).astype(np.float32), "b": np.arange(2, dtype=np.int16)}


def _per_vp_grouped(grid: Mapping, p: _P) -> dict[str, object]:
    return {"s": {"sum": float(np.sum(grid["a"])) + float(np.sum(grid["b"]))}}


def _per_vp_flat(a: np.ndarray, b: np.ndarray, p: _P) -> dict[str, object]:
    return {"s": {"sum": float(np.sum(a)) + float(np.sum(b))}}


def _per_scan_grouped(grid: Mapping, p: _P) -> dict[str, object]:
    return {"s": {"ids": sorted(grid), "sum": sum(float(np.sum(grid[i]["a"])) for i in sorted(grid))}}


def _per_scan_flat(a: Mapping, b: Mapping, p: _P) -> dict[str, object]:
    return {"s": {"ids": sorted(a), "sum": sum(float(np.sum(a[i])) for i in sorted(a))}}


def _pipeline(grouped: bool) -> Pipeline:
    make = Stage("make", _make, "1", "viewpoint", _P,
                 outputs={"a": Array(np.float32, ndim=1), "b": Array(np.int16, ndim=1)})
    wires = {"grid": Group("make", ("a", "b"))} if grouped else {"a": "make.a", "b": "make.b"}
    vp = Stage("per_vp", _per_vp_grouped if grouped else _per_vp_flat, "1", "viewpoint", _P, inputs=wires,
               outputs={"s": Json()})
    scan = Stage("per_scan", _per_scan_grouped if grouped else _per_scan_flat, "1", "scan", _P, inputs=wires,
                 outputs={"s": Json()})
    return Pipeline((make, vp, scan), Dataset(lambda p, root: {"s0": ["v0", "v1"], "s1": ["v2"]}, _P))


def _eng(tmp_path: Path, grouped: bool) -> Engine:
    cfg = Config(run=RunOptions(), sections={}, source="test")
    return Engine.from_config(cfg, pipeline=_pipeline(grouped), store=str(tmp_path / "store"),
                              manifests=str(tmp_path / "m"), data_root=str(tmp_path))


def test_a_group_delivers_its_members_and_keys_them_as_if_wired_alone(tmp_path: Path) -> None:
    from vln3d.pipeline.read import outputs

    grouped = _eng(tmp_path, grouped=True)
    assert run(grouped, progress=False).ok
    flat = _eng(tmp_path, grouped=False)  # the same stages with a and b wired one by one
    keys = {}
    for eng in (grouped, flat):
        with Planner(eng) as planner:
            units = list(planner.plan([s.name for s in eng.pipeline.order]).all())
        assert len(units) == 3 + 3 + 2 and all(u.state == "FRESH" for u in units), [(u.address, u.cause)
                                                                                    for u in units]
        keys[eng is grouped] = [u.key for u in units]
    assert keys[True] == keys[False]
    got = outputs(grouped, "per_scan@s0")["s"]
    assert got["ids"] == ["s0/v0", "s0/v1"]
    want = sum(float(np.sum(outputs(grouped, f"make@s0/{v}")["a"])) for v in ("v0", "v1"))
    assert got["sum"] == pytest.approx(want)
    vp = outputs(grouped, "per_vp@s1/v2")["s"]["sum"]
    assert vp == pytest.approx(float(np.sum(outputs(grouped, "make@s1/v2")["a"])) + 1.0)


def test_a_group_survives_replace_and_refuses_clashing_names() -> None:
    stage = _pipeline(grouped=True).stage("per_scan")
    again = dataclasses.replace(stage, version="2")
    assert again.groups == {"grid": ("a", "b")} and set(again.inputs) == {"a", "b"}
    with pytest.raises(DagError, match="group 'grid'"):
        Stage("x", _per_vp_grouped, "1", "viewpoint", _P, inputs={"a": "make.a", "grid": Group("make", ("a", "b"))},
              outputs={"s": Json()})
