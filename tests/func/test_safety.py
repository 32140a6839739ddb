"""Crash and concurrency safety, through the real CLI in subprocesses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections import Counter

import pytest

from cli_runs import cli_env, committed, pipeline_cmd, write_config
from conftest import read_log

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigkill_mid_stage_then_resume(tmp_path, jobs):
    log = tmp_path / "computed.log"
    cfg = write_config(tmp_path, sleep_s=0.25, viewpoints=8)
    env = cli_env(log)
    proc = subprocess.Popen(pipeline_cmd(cfg, tmp_path, "run", "--quiet", "--jobs", jobs), env=env,
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while len(committed(tmp_path / "store", "gen")) < 4:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "the run made no progress"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(0.3)  # let orphaned pool workers notice and exit
    done_before = committed(tmp_path / "store", "gen")
    assert 4 <= len(done_before) < 16
    verify = subprocess.run(pipeline_cmd(cfg, tmp_path, "verify"), env=env, capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    log.unlink()
    rerun = subprocess.run(pipeline_cmd(cfg, tmp_path, "run", "--quiet"), env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    recomputed = {line.split()[1] for line in read_log(log) if line.startswith("gen ")}
    assert not recomputed & done_before, "finished partitions were recomputed"
    assert len(recomputed) == 16 - len(done_before)
    status = subprocess.run(pipeline_cmd(cfg, tmp_path, "status", "--strict"), env=env, capture_output=True)
    assert status.returncode == 0
    verify = subprocess.run(pipeline_cmd(cfg, tmp_path, "verify"), env=env, capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout


def test_two_concurrent_runs_on_one_store(tmp_path):
    log = tmp_path / "computed.log"
    cfg = write_config(tmp_path, sleep_s=0.05, viewpoints=10)
    env = cli_env(log)
    procs = [subprocess.Popen(pipeline_cmd(cfg, tmp_path, "run", "--quiet"), env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, out + err
    counts = Counter(read_log(log))
    assert len(counts) == 20 + 20 + 2 + 1
    assert set(counts.values()) == {1}, "a unit was computed twice"
    verify = subprocess.run(pipeline_cmd(cfg, tmp_path, "verify"), env=env, capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout
    status = subprocess.run(pipeline_cmd(cfg, tmp_path, "status", "--strict"), env=env, capture_output=True)
    assert status.returncode == 0


def test_a_killed_resumable_stage_resumes_from_its_checkpoint(tmp_path):
    log = tmp_path / "computed.log"
    cfg = tmp_path / "train.yaml"
    cfg.write_text("run:\n  pipeline: engine_stages:TRAIN_PIPELINE\ntrain:\n  steps: 30\n  sleep_s: 0.1\n")
    env = cli_env(log)
    proc = subprocess.Popen(pipeline_cmd(cfg, tmp_path, "run", "--quiet"), env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while sum(line.startswith("train ") for line in read_log(log)) < 8:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sum(line.startswith("train ") for line in read_log(log))
    assert list((tmp_path / "store" / "work").iterdir())  # the checkpoint survived the kill
    log.unlink()
    rerun = subprocess.run(pipeline_cmd(cfg, tmp_path, "run", "--quiet", "--json"), env=env, capture_output=True,
                           text=True)
    assert rerun.returncode == 0, rerun.stderr
    steps = [int(line.split("step")[1]) for line in read_log(log) if line.startswith("train ")]
    assert steps[0] >= done - 1 and steps[-1] == 29  # resumed, not restarted
    assert not list((tmp_path / "store" / "work").iterdir())  # scratch (with its attempts' note) removed
    # the record counts both attempts: the killed one until its last checkpoint (>= 7 steps of 0.1 s)
    timing = json.loads(subprocess.run(pipeline_cmd(cfg, tmp_path, "inspect", "train@*", "--json"), env=env,
                                       capture_output=True, text=True).stdout)["timing"]
    first, last = timing["attempts"]
    assert first["seconds"] >= 0.7 and timing["seconds"] == pytest.approx(first["seconds"] + last["seconds"])
    # the result equals an uninterrupted run
    other = tmp_path / "other"
    other.mkdir()
    fresh = subprocess.run(pipeline_cmd(cfg, other, "run", "--quiet"), env={**env, "VLN3D_TEST_LOG": ""},
                           capture_output=True, text=True)
    assert fresh.returncode == 0
    a = json.loads(subprocess.run(pipeline_cmd(cfg, tmp_path, "inspect", "train@*", "--json"), env=env,
                                  capture_output=True, text=True).stdout)["outputs"]["model"]["content"]
    b = json.loads(subprocess.run(pipeline_cmd(cfg, other, "inspect", "train@*", "--json"), env=env,
                                  capture_output=True, text=True).stdout)["outputs"]["model"]["content"]
    assert a == b and a["steps"] == 30
