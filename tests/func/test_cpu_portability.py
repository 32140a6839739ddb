"""Bit-portability of the synthetic generator and the geometric stages: forcing other CPU code
paths on this machine (numpy and OpenBLAS baseline kernels, numba compiling for a generic x86-64
without FMA/AVX, libjpeg-turbo without SIMD, one thread) changes no stored byte. The committed
smoke manifests check the same across machines (tests/smoke/run.sh)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

pytestmark = pytest.mark.slow
PIPELINE = [sys.executable, "-m", "vln3d.cli"]
SIZE = ["--set", "dataset.synthetic.width=64", "--set", "dataset.synthetic.height=48",
        "--set", "dataset.synthetic.episodes_per_scan=4"]


def forced_env() -> dict[str, str]:
    from numpy._core._multiarray_umath import __cpu_dispatch__

    return {"NPY_DISABLE_CPU_FEATURES": " ".join(__cpu_dispatch__), "NUMBA_CPU_NAME": "generic",
            "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_CORETYPE": "Prescott",
            "JSIMD_FORCENONE": "1", "ATEN_CPU_CAPABILITY": "default"}


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _run(args: list[str], env: dict[str, str], cwd: Path) -> None:
    full = {**os.environ, **env, "PYTHONPATH": str(REPO / "src")}
    r = subprocess.run(args, env=full, cwd=cwd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]


def test_synth_writes_the_same_bytes_with_other_cpu_code_paths(tmp_path: Path) -> None:
    for name, env in (("default", {}), ("forced", forced_env())):
        _run([*PIPELINE, "synth", "--out", str(tmp_path / name), "--scans", "1", "--resolution", "64x48",
              "--episodes", "4", "--realism"], env, tmp_path)
    a, b = _tree(tmp_path / "default"), _tree(tmp_path / "forced")
    assert len(a) > 600 and a == b


def test_geometric_stages_store_the_same_bytes_with_other_cpu_code_paths(tmp_path: Path) -> None:
    for name, env in (("default", {}), ("forced", forced_env())):
        _run([*PIPELINE, "run", "--stage", "sample_queries", "--store", str(tmp_path / f"store-{name}"),
              "--manifests", str(tmp_path / f"m-{name}"), *SIZE], env, tmp_path)
    a, b = _tree(tmp_path / "m-default"), _tree(tmp_path / "m-forced")
    assert set(a) == {f"{s}/synth000000.lock.json" for s in ("cameras", "segment", "project", "voxelize",
                                                              "sample_queries")}
    assert a == b
    doc = json.loads((tmp_path / "m-forced" / "voxelize" / "synth000000.lock.json").read_text())
    assert all(e["outputs"]["counts"]["digest"].startswith("sha256:") for e in doc["partitions"].values())
    # the forced run really ran other code: its records name the switches and the generic target
    recs = [json.loads(p.read_text()) for p in (tmp_path / "store-forced" / "runs").rglob("*.json")]
    env = next(r["env"] for r in recs if r["stage"] == "project")
    assert env["isa_numba"] == "generic" and "NUMBA_CPU_NAME=generic" in env["cpu_switches"]


def test_the_generator_and_the_mesh_oracle_never_use_embree(tmp_path: Path, monkeypatch) -> None:
    o3d = pytest.importorskip("open3d")

    def refuse(*a, **k):
        raise AssertionError("Embree (RaycastingScene) was used: its hit distances depend on the CPU")

    monkeypatch.setattr(o3d.t.geometry, "RaycastingScene", refuse)
    from vln3d.data.layout import ScanLayout
    from vln3d.data.mapping import default_table
    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.data.synthetic.rig import intrinsics
    from vln3d.models.segmenters import MeshLabeler

    (s,) = generate(tmp_path / "mp", SynthParams(scans=1, width=32, height=24, episodes_per_scan=2), progress=False)
    lab = MeshLabeler(ScanLayout(tmp_path / "mp", s.scan).mesh_path, default_table())
    T = np.eye(4)
    T[:3, 3] = s.placed.positions[0]
    labels = lab.label(intrinsics(1, 32, 24), T, 32, 24)
    assert labels.shape == (24, 32) and (labels != 255).mean() > 0.9


def _generate_with(tmp: Path, name: str, perturb, monkeypatch) -> dict[str, str]:
    from vln3d.data.synthetic import render
    from vln3d.data.synthetic.generate import SynthParams, generate

    orig = render.Renderer.cast

    def cast(self, origins, directions):
        t, tri = orig(self, origins, directions)
        return perturb(t), tri

    monkeypatch.setattr(render.Renderer, "cast", cast)
    generate(tmp / name, SynthParams(scans=1, width=48, height=40, episodes_per_scan=2), progress=False)
    monkeypatch.setattr(render.Renderer, "cast", orig)
    return {k: v for k, v in _tree(tmp / name).items() if not k.startswith("preview")}


def test_stored_bytes_do_not_depend_on_the_last_bits_of_hit_distances(tmp_path: Path, monkeypatch) -> None:
    """A few float64 ulps (the most a different-but-correct float64 evaluation could move) change
    no file; Embree's float32-level error (~1e-7 relative, the cause of the cross-machine
    difference) changes many: the stored bytes hang on the caster's exactness, not on luck."""
    base = _generate_with(tmp_path, "base", lambda t: t, monkeypatch)

    def ulps(t: np.ndarray, n: int = 4) -> np.ndarray:
        for _ in range(n):
            t = np.nextafter(t, np.inf)
        return t

    assert _generate_with(tmp_path, "ulps", ulps, monkeypatch) == base
    f32 = _generate_with(tmp_path, "f32", lambda t: t * (1 + 2.0**-23), monkeypatch)
    changed = [k for k in base if f32.get(k) != base[k]]
    assert sum("depth" in k for k in changed) > 10
