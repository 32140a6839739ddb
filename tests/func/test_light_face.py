"""The face does not load the compute: reading the pipeline, its params and its code digests, and
the read-only commands, import neither torch nor open3d nor transformers, nor the numba kernels
(checked in a fresh interpreter from sys.modules)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vln3d.data.synthetic.generate import SynthParams, generate

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "open3d", "transformers", "numba", "scipy")

PROBE = """
import contextlib, io, json, sys
from vln3d.cli import main
codes = []
for args in json.loads(sys.argv[1]):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            codes.append(main(args))
        except SystemExit as e:  # --help
            codes.append(e.code)
print(json.dumps({"codes": codes, "heavy": [m for m in sys.argv[2].split(",") if m in sys.modules]}))
"""


def _probe(commands: list[list[str]], cwd: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    r = subprocess.run([sys.executable, "-c", PROBE, json.dumps(commands), ",".join(HEAVY)], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("face") / "mp"
    generate(root, SynthParams(scans=1, width=48, height=40, episodes_per_scan=4), progress=False)
    return root


def test_reading_every_pipeline_and_its_code_digests_imports_no_compute(tmp_path: Path) -> None:
    probe = """
import sys
from vln3d.config import load_config
from vln3d.pipeline import Engine
from vln3d.stages import (default_pipeline, navigation_pipeline, paper_pipeline, rgb_pipeline, rgb_tsv_3d_pipeline,
                          segmenter_pipeline)
for make in (default_pipeline, navigation_pipeline, paper_pipeline, rgb_pipeline, rgb_tsv_3d_pipeline,
             segmenter_pipeline):
    for s in make().stages:
        s.code_digest, s.legacy_code_digest, s.code_is_current("sha256:0")
for c in ("default", "paper", "paper-stage3", "ablation"):
    Engine.from_config(load_config(f"configs/{c}.yaml"), ignore={"ablate"}).params_digests
print([m for m in sys.argv[1].split(",") if m in sys.modules])
"""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    r = subprocess.run([sys.executable, "-c", probe, ",".join(HEAVY)], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"


def test_read_only_commands_import_no_compute(data_root: Path, tmp_path: Path) -> None:
    flags = ["--store", str(tmp_path / "store"), "--manifests", str(tmp_path / "m"), "--data-root", str(data_root)]
    got = _probe([["status", *flags], ["dag"], ["verify", *flags], ["inspect", *flags], ["--help"]], REPO)
    assert got["heavy"] == [], got
    assert got["codes"][1] == 0 and got["codes"][-1] == 0


def test_status_on_a_new_store_builds_nothing_and_says_so(tmp_path: Path) -> None:
    store, manifests = tmp_path / "store", tmp_path / "m"
    got = _probe([["status", "--store", str(store), "--manifests", str(manifests)],
                  ["status", "--store", str(store), "--manifests", str(manifests), "--strict"]], tmp_path)
    assert got == {"codes": [0, 1], "heavy": []}
    assert not store.exists() and not manifests.exists()  # no synthetic house rendered, nothing written
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    r = subprocess.run([sys.executable, "-m", "vln3d.cli", "status", "--store", str(store), "--manifests",
                        str(manifests)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.startswith(f"nothing has been computed in {store}: its dataset is not built")
    assert "cameras, " in r.stdout


def _loaded_by(args: list[str], modules: tuple[str, ...], cwd: Path) -> list[str]:
    probe = """
import contextlib, io, json, sys
from vln3d.cli import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        main(json.loads(sys.argv[1]))
    except SystemExit:
        pass
print(json.dumps([m for m in sys.argv[2].split(",") if m in sys.modules]))
"""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    r = subprocess.run([sys.executable, "-c", probe, json.dumps(args), ",".join(modules)], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_help_and_a_bad_command_load_no_engine(tmp_path: Path) -> None:
    """`pipeline --help` (and argparse's answer to a typo) builds its parser from the command
    modules alone: each handler imports the engine parts it uses (issue 30, item 11)."""
    engine = ("numpy", "yaml", "mcap", "orjson", "vln3d.pipeline.engine", "vln3d.config", "vln3d.stages")
    assert _loaded_by(["--help"], engine, tmp_path) == []
    assert _loaded_by(["statu"], engine, tmp_path) == []
    assert _loaded_by(["status", "--help"], engine, tmp_path) == []


def test_status_reads_no_mcap_nor_remote_code(data_root: Path, tmp_path: Path) -> None:
    """A plain `pipeline status` needs the engine, not the MCAP writer or the remote cache's code."""
    flags = ["--store", str(tmp_path / "store"), "--manifests", str(tmp_path / "m"), "--data-root", str(data_root)]
    got = _loaded_by(["status", *flags], ("mcap", "vln3d.pipeline.sync", "vln3d.store.remote_cache",
                                          "vln3d.pipeline.engine"), REPO)
    assert got == ["vln3d.pipeline.engine"]  # the probe is live: the engine itself is loaded


def test_the_pipeline_package_exports_its_names_when_asked() -> None:
    import vln3d.pipeline as p

    assert sorted(p.__all__) == sorted(p._EXPORTS)
    for name in p.__all__:
        assert getattr(p, name).__name__ == name
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        p.Nope  # noqa: B018
    import vln3d.pipeline.status  # noqa: F401  a submodule named like an exported function
    from vln3d.pipeline import status

    assert callable(status) and status.__module__ == "vln3d.pipeline.status"
