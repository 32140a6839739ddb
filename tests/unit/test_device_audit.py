"""The device audit (tests/helpers/device_audit.py) catches each mistake it names, on a CPU: the
checks of tests/func/test_devices.py could not fail otherwise. Each case is a small function with
one CUDA-only bug, run under the audit with this file's code audited (tensors made inside it)."""

from __future__ import annotations

import numpy as np
import torch
from device_audit import DeviceAudit
from torch import nn

from vln3d.devices import to_device

HERE = (__file__,)
CPU = torch.device("cpu")


def _audit(fn) -> DeviceAudit:
    with DeviceAudit(roots=HERE) as audit:
        fn()
    return audit


def _on_device(n: int) -> torch.Tensor:
    return to_device(np.arange(n, dtype=np.float32), CPU)


def test_a_factory_call_without_a_device_is_named() -> None:
    audit = _audit(lambda: _on_device(3) + torch.zeros(3))
    assert [p.split(":")[0] for p in audit.problems] == ["factory", "mixed"], audit.problems
    assert "torch.zeros() without a device" in audit.problems[0]
    assert not _audit(lambda: _on_device(3) + torch.zeros(3, device=CPU)).problems


def test_a_host_array_used_on_the_device_without_a_move() -> None:
    host = np.arange(4, dtype=np.float32)
    audit = _audit(lambda: _on_device(4) * torch.from_numpy(host))
    assert [p.split(":")[0] for p in audit.problems] == ["mixed"], audit.problems
    assert "host tensor of shape (4,)" in audit.problems[0]
    assert not _audit(lambda: _on_device(4) * to_device(host, CPU)).problems
    assert not _audit(lambda: _on_device(4) * torch.from_numpy(host[:1]).reshape(())).problems  # a 0-dim scalar


def test_a_parameter_left_on_the_cpu() -> None:
    def run(move_both: bool) -> None:
        a, b = nn.Linear(3, 3), nn.Linear(3, 3)
        a.to(CPU)
        if move_both:
            b.to(CPU)
        b(a(to_device(np.ones((2, 3), np.float32), CPU)))

    audit = _audit(lambda: run(False))
    assert audit.problems and all(p.startswith("mixed:") for p in audit.problems), audit.problems
    assert not _audit(lambda: run(True)).problems


def test_numpy_of_a_device_tensor_and_host_syncs_are_counted() -> None:
    def loop() -> None:
        x = _on_device(6)
        for _ in range(3):
            _ = x.sum().item()  # a sync per step
            _ = x[x > 2]  # a boolean mask: a sync too
        x.cpu().numpy()  # one copy, then numpy of a host tensor: fine

    audit = _audit(loop)
    assert not audit.problems, audit.problems
    assert sorted(audit.syncs.values()) == [1, 3, 3]
    audit = _audit(lambda: _on_device(2).numpy())
    assert [p.split(":")[0] for p in audit.problems] == ["numpy"]


def test_outside_the_audited_code_nothing_is_reported() -> None:
    original = torch.from_numpy
    with DeviceAudit(roots=("/nowhere",)) as audit:
        _ = _on_device(2) + torch.zeros(2)
        assert torch.from_numpy is not original  # patched to tag host arrays
    assert not audit.problems and not audit.syncs
    assert torch.from_numpy is original
