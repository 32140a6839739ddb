"""Run records name the CPU and the code paths each library used (vln3d.cpuinfo)."""

from __future__ import annotations

import pytest

from vln3d.cpuinfo import SWITCHES, cpu_environment


def test_the_cpu_and_each_librarys_code_path_are_named(monkeypatch: pytest.MonkeyPatch) -> None:
    import numba  # noqa: F401
    import numpy  # noqa: F401
    import torch

    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")  # torch's other kernel family (convolutions)
    env = cpu_environment()
    assert env["cpu"] and env["cpu_count"].isdigit()
    assert env["isa_torch"] == str(torch.backends.cpu.get_cpu_capability())
    assert env["isa_numpy"]  # baseline + the dispatched targets this CPU has
    assert env["isa_numba"]
    assert "ATEN_CPU_CAPABILITY=default" in env["cpu_switches"]
    assert "ONEDNN_MAX_CPU_ISA=AVX2" in env["cpu_switches"]
    for k in SWITCHES:
        monkeypatch.delenv(k, raising=False)
    assert "cpu_switches" not in cpu_environment()
