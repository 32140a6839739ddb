"""The CLI in subprocesses, on the helper stages: environment, configs, commands, committed units."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from vln3d.store import RecordStore

HELPERS = Path(__file__).parent


def cli_env(log: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HELPERS), env.get("PYTHONPATH", "")])
    env["VLN3D_TEST_LOG"] = str(log)
    return env


def write_config(tmp: Path, sleep_s: float, viewpoints: int) -> Path:
    cfg = tmp / "slow.yaml"
    cfg.write_text(
        "run:\n  pipeline: engine_stages:PIPELINE\n"
        f"dataset:\n  scans: 2\n  viewpoints: {viewpoints}\n"
        f"gen:\n  sleep_s: {sleep_s}\n"
    )
    return cfg


def pipeline_cmd(cfg: Path, tmp: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "vln3d", *extra[:1], "--config", str(cfg),
            "--store", str(tmp / "store"), "--manifests", str(tmp / "manifests"), *extra[1:]]


def committed(store: Path, stage: str) -> set[str]:
    return {r["partition"] for r in RecordStore(store).iter_records() if r["stage"] == stage}
