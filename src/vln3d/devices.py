"""Where and how wide a stage's torch work runs: the ``device`` resolver and ``torch_threads``."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

from vln3d.errors import ConfigError


def resolve_device(name: str, where: str = "device") -> torch.device:
    """``auto``: CUDA when it is available, else CPU; any other name as torch spells it. A
    ConfigError naming ``where`` when the device is unknown or not on this machine."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"{where}: {name!r} is not a device (use auto, cpu, cuda or cuda:N)") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{where}: {name!r} but CUDA is not available here (use auto or cpu)")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"{where}: {name!r}: only cpu and cuda are supported")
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
