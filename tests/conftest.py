"""Shared fixtures: the helper stages on sys.path, engines on temporary stores."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

HELPERS = Path(__file__).parent / "helpers"
sys.path.insert(0, str(HELPERS))

from realdata import FULL_ROOT  # noqa: E402
from vln3d.config import Config, RunOptions  # noqa: E402
from vln3d.pipeline import Engine, load_pipeline  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = FULL_ROOT  # $VLN3D_TEST_DATA, else ../shared/data (may not exist: tests skip, saying HOW)
SKIP_NO_SHARED = ("needs the project's real Matterport3D samples (a .conf excerpt, 36 real views; licence-gated, "
                  "not in the public download): set VLN3D_TEST_DATA to a folder laid out like ../shared/data")


def same_manifests(a: Engine, b: Engine) -> None:
    """Every manifest of ``a`` is byte for byte in ``b`` (and there is at least one)."""
    from vln3d.store.manifests import iter_manifests

    found = list(iter_manifests(a.manifests_root))
    assert found
    for _, _, p in found:
        assert (b.manifests_root / p.relative_to(a.manifests_root)).read_bytes() == p.read_bytes()


def read_log(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


@pytest.fixture
def test_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "computed.log"
    monkeypatch.setenv("VLN3D_TEST_LOG", str(path))
    return path


@pytest.fixture
def make_engine(tmp_path: Path) -> Callable[..., Engine]:
    """make_engine(sections={...}, ref="engine_stages:PIPELINE", **engine kwargs)."""

    def factory(sections: dict[str, Any] | None = None, ref: str = "engine_stages:PIPELINE",
                **kwargs: Any) -> Engine:
        config = Config(run=RunOptions(pipeline=ref), sections=sections or {}, source="test")
        kwargs.setdefault("store", str(tmp_path / "store"))
        kwargs.setdefault("manifests", str(tmp_path / "manifests"))
        kwargs.setdefault("data_root", str(tmp_path / "data"))
        return Engine.from_config(config, pipeline=load_pipeline(ref), **kwargs)

    return factory
