"""The committed configs stay loadable and configs/default.yaml stays the built-in default."""

from pathlib import Path

import pytest

from vln3d.cli.common import COMMAND_SECTIONS
from vln3d.config import load_config
from vln3d.pipeline import Engine, run

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_default_yaml_equals_the_builtin_defaults():
    written = Engine.from_config(load_config(CONFIGS / "default.yaml"))
    builtin = Engine.from_config(load_config(None))
    assert written.params == builtin.params
    assert written.dataset_params == builtin.dataset_params


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("**/*.yaml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_config_loads(path):
    Engine.from_config(load_config(path), ignore=COMMAND_SECTIONS)  # as every command but ablate reads it


def test_engine_demo_runs(tmp_path):
    eng = Engine.from_config(load_config(CONFIGS / "engine-demo.yaml"), store=str(tmp_path / "s"),
                             manifests=str(tmp_path / "m"))
    rep = run(eng, progress=False)
    assert rep.ok and [s.ran for s in rep.stages] == [24, 24, 2, 1]


def test_the_five_setting_configs_are_the_settings_ablate_runs():
    """configs/settings/<slug>.yaml run one setting alone: the same train_navigator params and
    manifests as `pipeline ablate --config configs/ablation.yaml` (so either finds the other's units)."""
    from vln3d.experiments.ablate import SETTINGS, SLUGS, setting_config, split_config

    base, params = split_config(load_config(CONFIGS / "ablation.yaml"))
    for name in SETTINGS:
        via_ablate = Engine.from_config(setting_config(base, name, params, Path("out/ablation/3d.safetensors")))
        alone = Engine.from_config(load_config(CONFIGS / "settings" / f"{SLUGS[name]}.yaml"), ignore=COMMAND_SECTIONS)
        assert alone.params == via_ablate.params, name
        assert alone.manifests_root == via_ablate.manifests_root, name


def test_table2_shares_the_fold_configs_upstream_units():
    """configs/table2.yaml (issue 31) reads F_sem from configs/fold.yaml's encoder trained on the
    learned labels: the same segment, pretrain and encode params as the region-query study's
    fold-learned variant (so neither retrains the other's units), and the navigator schedule of
    configs/nav-synthetic.yaml."""
    from vln3d.config import apply_overrides
    from vln3d.experiments.ablate import split_config

    learned = ["segment.segmenter=hf", "segment.model_dir=models/segmenter-synthetic"]
    base, params = split_config(apply_overrides(load_config(CONFIGS / "table2.yaml"), learned[1:]))
    table2 = Engine.from_config(base)
    fold = Engine.from_config(apply_overrides(load_config(CONFIGS / "fold.yaml"), learned))
    nav = Engine.from_config(load_config(CONFIGS / "nav-synthetic.yaml"))
    for stage in ("segment", "project", "voxelize", "sample_queries", "pretrain", "encode"):
        assert table2.params[stage] == fold.params[stage], stage
    assert table2.params["pretrain"].encoder.fold_stage == 2 and table2.params["pretrain"].head.skip_stage == -1
    assert table2.params["train_navigator"].schedule == nav.params["train_navigator"].schedule
    assert table2.dataset_params == nav.dataset_params and params.distill_iterations == 400
