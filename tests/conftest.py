"""Shared fixtures: the helper stages on sys.path, engines on temporary stores."""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

HELPERS = Path(__file__).parent / "helpers"
sys.path.insert(0, str(HELPERS))
# the code-digest cache is per user (~/.cache/vln3d): the tests keep theirs apart (workers inherit it)
os.environ.setdefault("VLN3D_CACHE_DIR", tempfile.mkdtemp(prefix="vln3d-test-cache-"))

from realdata import FULL_ROOT  # noqa: E402
from vln3d.config import Config, RemoteOptions, RunOptions  # noqa: E402
from vln3d.pipeline import Engine, Pipeline, load_pipeline  # noqa: E402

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


_TOY_DATA = object()  # data_root not given: the helper stages' folder under root


def new_engine(root: Path, name: str = "", remote: str | RemoteOptions | None = None,
               ref: str = "engine_stages:PIPELINE", sections: dict[str, Any] | None = None,
               run_options: dict[str, Any] | None = None, *, pipeline: Pipeline | None = None,
               config: Config | None = None, data_root: Any = _TOY_DATA, **kwargs: Any) -> Engine:
    """The one engine factory of the tests. By default the helper stages (``ref``) over ``root``;
    ``pipeline`` (an object: the project's pipelines) or ``config`` (a loaded config, its own
    pipeline) instead. A store and manifests of their own when ``name`` is given (``store-<name>``,
    ``m-<name>``), else ``store`` and ``manifests``; a remote cache (a URL or RemoteOptions);
    ``run_options`` for the config's ``run:``; ``data_root`` (None: the built-in synthetic demo);
    any other Engine.from_config keyword (store=, manifests=, scans=, ignore=, ...)."""
    if config is None:
        remote_options = remote if isinstance(remote, RemoteOptions) else RemoteOptions(url=remote or "")
        run = RunOptions(pipeline=ref, **(run_options or {})) if pipeline is None else RunOptions(**(run_options or {}))
        config = Config(run=run, sections=sections or {}, source="test", remote=remote_options)
    kwargs.setdefault("store", str(root / (f"store-{name}" if name else "store")))
    kwargs.setdefault("manifests", str(root / (f"m-{name}" if name else "manifests")))
    if data_root is _TOY_DATA:
        data_root = root / "data" if pipeline is None and config.run.pipeline == ref else None
    if pipeline is None and config.run.pipeline == ref:
        pipeline = load_pipeline(ref)
    return Engine.from_config(config, pipeline=pipeline, data_root=None if data_root is None else str(data_root),
                              **kwargs)




@pytest.fixture
def make_engine(tmp_path: Path) -> Callable[..., Engine]:
    """make_engine(sections={...}, ref="engine_stages:PIPELINE", **toy_engine kwargs) on this test's tmp_path."""

    def factory(sections: dict[str, Any] | None = None, ref: str = "engine_stages:PIPELINE",
                **kwargs: Any) -> Engine:
        return new_engine(tmp_path, ref=ref, sections=sections, **kwargs)

    return factory


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every unit test is in the edit loop (the ``fast`` marker); func modules mark themselves."""
    unit = Path(__file__).parent / "unit"
    for item in items:
        if Path(str(item.fspath)).is_relative_to(unit):
            item.add_marker(pytest.mark.fast)
