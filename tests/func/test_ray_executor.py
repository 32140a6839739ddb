"""The Ray executor on a local Ray cluster started by the test: the same results and manifests
as the local executor, failures per partition (a stage error, a worker that dies), resources."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import HELPERS, new_engine, read_log
from vln3d.config import StageResources
from vln3d.errors import Vln3dError
from vln3d.pipeline import Engine, run
from vln3d.store.manifests import iter_manifests

pytest.importorskip("ray")
pytestmark = pytest.mark.slow  # Ray clusters start in seconds each: `make test-slow` (CI runs it after `make test`)


@pytest.fixture
def ray_env(monkeypatch: pytest.MonkeyPatch) -> None:
    # Ray workers are fresh processes: they find the helper stages through PYTHONPATH
    monkeypatch.setenv("PYTHONPATH", str(HELPERS))
    monkeypatch.setenv("RAY_DEDUP_LOGS", "0")


def _engine(tmp: Path, name: str, sections: dict | None = None, **run_opts) -> Engine:
    return new_engine(tmp, name, sections=sections, run_options=run_opts)


def test_ray_gives_the_same_results_and_manifests(tmp_path: Path, ray_env: None, test_log: Path) -> None:
    local = _engine(tmp_path, "local")
    assert run(local, progress=False).ok
    test_log.unlink()
    ray = _engine(tmp_path, "ray", resources={"square": StageResources(num_cpus=0.5)})
    rep = run(ray, executor="ray", jobs=2, progress=False)
    assert rep.ok, rep.failures
    assert [(s.stage, s.ran) for s in rep.stages] == [("gen", 8), ("square", 8), ("total", 2), ("summary", 1)]
    assert len(read_log(test_log)) == 19  # every unit computed once, in the Ray workers
    for _, _, p in iter_manifests(local.manifests_root):
        assert (tmp_path / "m-ray" / p.relative_to(local.manifests_root)).read_bytes() == p.read_bytes()
    test_log.unlink()
    assert run(_engine(tmp_path, "ray"), executor="ray", jobs=2, progress=False).ok
    assert read_log(test_log) == []  # all cached: nothing is scheduled


def test_ray_reports_failures_per_partition(tmp_path: Path, ray_env: None, test_log: Path) -> None:
    bad = {"gen": {"fail": ["s0/v1"], "crash": ["s1/v2"]}}
    eng = _engine(tmp_path, "f", bad, ray_retries=1)
    rep = run(eng, executor="ray", jobs=2, keep_going=True, progress=False)
    failures = dict(rep.failures)
    assert set(failures) == {"gen@s0/v1", "gen@s1/v2"}
    assert "synthetic failure of s0/v1" in failures["gen@s0/v1"]
    assert "Ray worker failed after 1 retries" in failures["gen@s1/v2"]
    gen = next(s for s in rep.stages if s.stage == "gen")
    assert (gen.ran, gen.failed) == (6, 2)
    test_log.unlink(missing_ok=True)
    rep = run(_engine(tmp_path, "f", bad, ray_retries=1), executor="ray", jobs=2, keep_going=True, progress=False)
    # the six that succeeded are cached: only the two failed partitions are tried again
    assert {line.split()[1] for line in read_log(test_log) if line.startswith("gen")} == {"s0/v1", "s1/v2"}
    assert next(s for s in rep.stages if s.stage == "gen").cached == 6


def test_ray_resources_must_name_stages(tmp_path: Path, ray_env: None) -> None:
    eng = _engine(tmp_path, "r", resources={"nope": StageResources()})
    with pytest.raises(Vln3dError, match=r"run.resources names unknown stage\(s\) \['nope'\]"):
        run(eng, executor="ray", jobs=1, progress=False)


DRIVER = """
import sys
sys.path.insert(0, {helpers!r})
from pathlib import Path
from conftest import new_engine
from vln3d.pipeline import run
eng = new_engine(Path({root!r}), "k", sections={{"gen": {{"sleep_s": 1.5}}, "square": {{}}}},
                 run_options={{}}, data_root=Path({root!r}) / "data")
run(eng, executor="ray", jobs=2, progress=False)
"""


def _records(root: Path) -> int:
    return len(list((root / "store-k" / "runs").rglob("*.json")))


def _driver(tmp_path: Path) -> tuple[object, list[int]]:
    """A driver running slow units under Ray, once it has committed some (and the cluster's pids)."""
    import subprocess
    import sys
    import time

    from vln3d.pipeline.ray_reaper import tree

    code = DRIVER.format(helpers=str(HELPERS), root=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=str(Path(__file__).parents[1]))
    deadline = time.monotonic() + 120
    while _records(tmp_path) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert proc.poll() is None and _records(tmp_path) >= 2, "the driver did not get going"
    return proc, [p for p in tree([proc.pid]) if p != proc.pid]


def _gone(pids: list[int], within_s: float) -> list[int]:
    import time

    from vln3d.pipeline.driver import start_time

    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline and any(start_time(p) for p in pids):
        time.sleep(0.5)
    return [p for p in pids if start_time(p)]


def test_after_kill_9_of_the_driver_workers_commit_nothing_and_the_cluster_stops(tmp_path: Path, ray_env: None
                                                                                  ) -> None:
    import signal
    import time

    proc, cluster = _driver(tmp_path)
    assert cluster  # the GCS server, the raylet, the workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)
    after = _records(tmp_path)
    time.sleep(6.0)  # the units in flight finish meanwhile: none of them is committed
    assert _records(tmp_path) == after < 19
    left = _gone(cluster, 15.0)
    assert left == [], [Path(f"/proc/{p}/cmdline").read_bytes()[:200] for p in left]


def test_sigterm_of_the_driver_shuts_its_cluster_down(tmp_path: Path, ray_env: None) -> None:
    import signal

    proc, cluster = _driver(tmp_path)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) != 0
    assert _gone(cluster, 15.0) == []
