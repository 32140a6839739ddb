"""Device bugs caught on a CPU: a TorchFunctionMode that follows every tensor as *host* or *device*.

On a CPU machine the device is the CPU, so a tensor left there by mistake works and the bug shows
only on the first GPU. :class:`DeviceAudit` tells the two apart by how a tensor was made:

- *host*: ``torch.from_numpy`` (patched while the audit runs), a factory call without a device (or
  with the string ``"cpu"``), ``.cpu()`` / ``.to("cpu")``, and what is computed from host tensors
  only (a module's parameters start as host tensors: ``nn.Linear`` makes them with a factory);
- *device*: ``.to(d)`` with a ``torch.device`` (how vln3d moves things to the stage's device),
  a factory call given a ``torch.device``, and what is computed from a device tensor.

It reports (``problems``), each with the vln3d line that did it:

- ``factory``: a factory call in vln3d's code without an explicit ``device=`` (on CUDA: a CPU
  tensor), outside a module's ``__init__`` (parameters move with their module: see ``mixed``);
- ``mixed``: an op between a device tensor and a host tensor that is not a 0-dim scalar (on CUDA:
  "Expected all tensors to be on the same device"; a parameter left on the CPU shows this way);
- ``numpy``: ``.numpy()`` / ``np.asarray`` of a device tensor (on CUDA: an error; call ``.cpu()``);

and counts host syncs (``syncs``: a device tensor's ``.item()``, ``bool()``, ``.cpu()``,
``.tolist()``, ``nonzero``, boolean-mask indexing ...) by the line that asked for them, so a test
can hold the step loop to the copies it allows (lines marked ``# sync: per step`` / ``per rollout``).
Unknown tensors (gradients made by autograd, files read by safetensors) are neither and pass.
"""

from __future__ import annotations

import collections
import linecache
import sys
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten

HOST, DEVICE = "host", "device"
SRC = str(Path(__file__).resolve().parents[2] / "src" / "vln3d")
FACTORIES = {"zeros", "ones", "empty", "full", "tensor", "as_tensor", "arange", "rand", "randn", "randint", "eye",
             "linspace", "scalar_tensor", "randperm"}
SYNCS = {"item", "tolist", "__bool__", "__float__", "__int__", "__index__", "nonzero", "masked_select", "cpu",
         "numpy", "__array__", "unique", "allclose", "equal"}
MOVES = {"to", "cuda", "pin_memory", "copy_", "cpu", "contiguous"}


def _frame_in(roots: tuple[str, ...], depth: int) -> tuple[str, int, str] | None:
    """The innermost frame in ``roots``' source: (file, line, function), or None."""
    f = sys._getframe(depth)
    while f is not None:
        if f.f_code.co_filename.startswith(roots):
            return f.f_code.co_filename, f.f_lineno, f.f_code.co_name
        f = f.f_back
    return None


def _caller_in(roots: tuple[str, ...], depth: int) -> tuple[str, int, str] | None:
    """The immediate caller outside torch's dispatch machinery, when it is in ``roots``."""
    f = sys._getframe(depth)
    while f is not None and ("torch/overrides" in f.f_code.co_filename or f.f_code.co_filename == __file__
                             or "torch/utils/_device" in f.f_code.co_filename):
        f = f.f_back
    if f is not None and f.f_code.co_filename.startswith(roots):
        return f.f_code.co_filename, f.f_lineno, f.f_code.co_name
    return None


def _moving_a_module() -> bool:
    """Inside ``nn.Module.to()`` / ``_apply``: the parameter itself is what moves."""
    f = sys._getframe(2)
    for _ in range(4):
        if f is None:
            return False
        if f.f_code.co_filename.endswith("torch/nn/modules/module.py"):
            return True
        f = f.f_back
    return False


class DeviceAudit(TorchFunctionMode):
    """Use as ``with DeviceAudit() as audit: ...``; then read ``audit.problems`` and ``audit.syncs``.
    ``roots``: whose code is audited (vln3d's source; a test adds its own file)."""

    def __init__(self, roots: tuple[str, ...] = (SRC,)) -> None:
        super().__init__()
        self.roots = roots
        self._tags: dict[int, tuple[weakref.ref, str]] = {}
        self.problems: list[str] = []
        self.syncs: collections.Counter[tuple[str, int, str]] = collections.Counter()
        self._seen: set[tuple] = set()
        self._from_numpy: Callable | None = None

    # ---- tags
    def tag(self, t: Any, kind: str) -> None:
        if isinstance(t, torch.Tensor):
            key = id(t)
            self._tags[key] = (weakref.ref(t, lambda _, k=key: self._tags.pop(k, None)), kind)

    def kind(self, t: torch.Tensor) -> str | None:
        entry = self._tags.get(id(t))
        if entry is not None and entry[0]() is t:
            return entry[1]
        # a parameter never moved: made on the host (nn.Parameter wraps its factory's tensor anew)
        return HOST if isinstance(t, torch.nn.Parameter) else None

    # ---- the mode
    def __enter__(self) -> DeviceAudit:
        self._from_numpy = torch.from_numpy
        audit = self

        def from_numpy(a: Any) -> torch.Tensor:
            t = audit._from_numpy(a)
            audit.tag(t, HOST)
            return t

        torch.from_numpy = from_numpy
        super().__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        super().__exit__(*exc)
        torch.from_numpy = self._from_numpy

    def _report(self, what: str, where: tuple[str, int, str] | None, detail: str) -> None:
        if where is None:
            return
        key = (what, where[0], where[1])
        if key not in self._seen:
            self._seen.add(key)
            rel = where[0].removeprefix(str(Path(SRC).parent) + "/")
            self.problems.append(f"{what}: {rel}:{where[1]} ({where[2]}): {detail}")

    def __torch_function__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = kwargs or {}
        name = getattr(func, "__name__", "")
        tensors = [t for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)]
        kinds = [self.kind(t) for t in tensors]
        on_device = any(k == DEVICE for k in kinds)
        if name in SYNCS and tensors and kinds[0] == DEVICE:
            where = _frame_in(self.roots, 2)
            if name in ("numpy", "__array__"):
                self._report("numpy", where, f"{name}() of a device tensor (on CUDA an error: .cpu() first)")
            if where is not None:
                self.syncs[where] += 1
        elif name == "__getitem__" and len(tensors) > 1 and on_device and kinds[0] == DEVICE:
            index = tensors[1]
            if index.dtype == torch.bool and self.kind(index) == DEVICE:
                where = _frame_in(self.roots, 2)
                if where is not None:
                    self.syncs[where] += 1  # a boolean mask's size is known only on the host
        if name not in MOVES and name != "__getitem__" and on_device:
            host = [t for t, k in zip(tensors, kinds, strict=True) if k == HOST and t.dim() > 0]
            if host:
                self._report("mixed", _frame_in(self.roots, 2), f"{name}() of a device tensor and a host tensor "
                             f"of shape {tuple(host[0].shape)} (on CUDA: not on the same device)")
        if name in FACTORIES and "device" not in kwargs:
            where = _caller_in(self.roots, 2)
            if where is not None and where[2] != "__init__":  # a module's parameters: moved with the module
                self._report("factory", where, f"torch.{name}() without a device")
        out = func(*args, **kwargs)
        if name in ("to", "cuda", "cpu") and out is (args[0] if args else None) and not _moving_a_module():
            # on a CPU a move to the CPU is the tensor itself; on a GPU it would be another tensor
            # (the original stays where it was): an alias plays that part
            out = out.view_as(out)
        self._tag_out(name, args, kwargs, kinds, out)
        return out

    def _tag_out(self, name: str, args: tuple, kwargs: dict, kinds: list, out: Any) -> None:
        if name in FACTORIES:
            dev = kwargs.get("device")
            kind = DEVICE if isinstance(dev, torch.device) else HOST
        elif name == "cpu":
            kind = HOST
        elif name in ("to", "cuda"):
            target = kwargs.get("device", next((a for a in args[1:] if isinstance(a, (str, torch.device))), None))
            if name == "cuda" or isinstance(target, torch.device):
                kind = DEVICE
            elif isinstance(target, str):
                kind = HOST if target == "cpu" else DEVICE
            else:  # a dtype change: where it was
                kind = kinds[0] if kinds else None
        elif any(k == DEVICE for k in kinds):
            kind = DEVICE
        elif any(k == HOST for k in kinds):
            kind = HOST
        else:
            kind = None
        if kind is not None:
            for t in tree_flatten(out)[0]:
                self.tag(t, kind)

    # ---- what a test asks
    def syncs_in(self, module: str) -> Iterator[tuple[tuple[str, int, str], int]]:
        """(where, count) of the syncs whose vln3d line is in ``module`` (a path under vln3d/)."""
        for where, n in self.syncs.items():
            if where[0].endswith(module):
                yield where, n

    @staticmethod
    def marker(where: tuple[str, int, str]) -> str:
        """The ``# sync: ...`` marker of a line ("per step", "per rollout"; "" when it has none)."""
        line = linecache.getline(where[0], where[1])
        return " ".join(line.split("# sync:", 1)[1].split()[:2]) if "# sync:" in line else ""
