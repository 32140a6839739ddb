"""The committed configs stay loadable and configs/default.yaml stays the built-in default."""

from pathlib import Path

import pytest

from vln3d.config import load_config
from vln3d.pipeline import Engine

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_default_yaml_equals_the_builtin_defaults():
    written = Engine.from_config(load_config(CONFIGS / "default.yaml"))
    builtin = Engine.from_config(load_config(None))
    assert written.params == builtin.params
    assert written.dataset_params == builtin.dataset_params


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_every_config_loads(path):
    Engine.from_config(load_config(path))
