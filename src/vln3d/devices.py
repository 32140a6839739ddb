"""Where, how wide and in what precision a stage's torch work runs: the ``device`` resolver,
``torch_threads``, ``autocast`` (bf16) and ``matmul_precision`` (TF32), and host <-> device moves.

Every torch stage takes ``device`` (auto | cpu | cuda | cuda:N, not keyed: the same results to
float tolerance), ``precision`` (fp32 | bf16) and ``tf32`` (both keyed when set: they change
results beyond float tolerance); what a unit ran on goes into its run record's ``runtime``
(:func:`vln3d.runtime.note`)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numpy as np
import torch

from vln3d.errors import ConfigError


def resolve_device(name: str, where: str = "device") -> torch.device:
    """``auto``: CUDA when it is available, else CPU; any other name as torch spells it. A
    ConfigError naming ``where`` when the device is unknown or not on this machine."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"{where}: {name!r} is not a device (use auto, cpu, cuda or cuda:N)") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{where}: {name!r} but CUDA is not available here (use auto or cpu)")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"{where}: {name!r}: only cpu and cuda are supported")
    if dev.type == "cuda" and dev.index is None:  # the current GPU: a data-parallel rank's own (distributed.launch)
        dev = torch.device("cuda", torch.cuda.current_device())
    return dev


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run with ``n`` torch threads (0 = all cores), restoring the previous setting."""
    prev = torch.get_num_threads()
    torch.set_num_threads(n if n > 0 else (os.cpu_count() or 1))
    try:
        yield
    finally:
        torch.set_num_threads(prev)


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """The forward pass's precision: ``fp32`` (nothing changes) or ``bf16`` (torch autocast to
    bfloat16 on ``device``'s type: matmuls and convolutions in bf16, reductions and losses in fp32)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise ConfigError(f"precision: {precision!r}: use fp32 or bf16")
    return torch.autocast(device.type, dtype=torch.bfloat16)


@contextlib.contextmanager
def matmul_precision(tf32: bool) -> Iterator[None]:
    """With ``tf32``, CUDA float32 matmuls and convolutions run on TF32 tensor cores (10-bit
    mantissa), restoring the previous flags after. CUDA-only flags: nothing changes on a CPU."""
    if not tf32:
        yield
        return
    prev = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = True
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = prev


def to_device(array: np.ndarray, device: torch.device) -> torch.Tensor:
    """A host array as a tensor on ``device``: on CUDA through pinned memory with a non-blocking
    copy (the copy overlaps the work already queued); on the CPU the array's own memory, no copy."""
    if device.type == "cpu":  # .to() is the tensor itself, strides too (torch's CPU kernels sum by strides)
        return torch.from_numpy(array).to(device)
    host = torch.from_numpy(np.ascontiguousarray(array))
    return (host.pin_memory() if device.type == "cuda" else host).to(device, non_blocking=True)


def on_host(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state dict's tensors on the CPU (what safetensors and outputs store); the same tensors on a CPU."""
    return {k: v.detach().cpu() for k, v in state.items()}
