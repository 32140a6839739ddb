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
