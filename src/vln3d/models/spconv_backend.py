"""The ``spconv`` backend: the layers of :mod:`vln3d.models.sparse_conv`, computed by spconv.

Backends (``backend`` of the ``pretrain`` and ``encode`` stages, or :meth:`SemanticEncoder.use_backend`):

- ``torch``: the pure-PyTorch gather-scatter; any device, forward and backward.
- ``spconv``: spconv's kernels (``pip install spconv-cu120`` or the build for your CUDA), with
  the same weights: a layer keeps its ``nn.Conv3d``-layout weight, so checkpoints do not depend on
  the backend, and spconv gets a re-laid-out view of it on every call (gradients flow back).
- ``auto``: spconv on a CUDA device when it is installed, torch otherwise.

spconv runs only where it is correct. On CUDA: forward and backward. On CPU (spconv's CPU build,
2.3.8): forward only and with one torch thread, because with two threads it returned wrong sums
(max error 0.52 and 1.04 on unit-scale inputs, against 2e-16 with one; ``tests/unit/test_spconv_backend.py``
checks the one-thread case) and its backward asserts CUDA. Any other use is refused with an error
that says why. Index tensors are handed over as contiguous int32: spconv silently miscomputes
with non-contiguous ones. Pointwise (1 x 1 x 1, stride 1) layers are a plain matmul here and
never reach spconv: its 1x1 shortcut (``torch.mm(features, weight.view(Cin, Cout))``) reads its
own default (KRSC, Cout-first) weight layout wrongly, found by comparing the demo's encoded
features (max error 4.8 on values up to 5) and now covered by the tests.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

import torch

from vln3d.errors import ConfigError

if TYPE_CHECKING:
    from vln3d.models.sparse_conv import SparseTensor, _SparseConvBase

BACKENDS = ("auto", "torch", "spconv")
INSTALL = "install the spconv build for your CUDA (e.g. pip install spconv-cu120)"


class SpconvUnsafeError(RuntimeError):
    """spconv was asked to run where it is known to compute wrong results or to fail."""


def available() -> bool:
    """Whether spconv is installed (checked without importing it; an install that cannot be
    imported fails at first use with an error that says so)."""
    return importlib.util.find_spec("spconv") is not None


def resolve_backend(name: str, device: torch.device | str, where: str = "backend", training: bool = False,
                    threads: int | None = None) -> str:
    """``torch`` or ``spconv`` for ``name`` on ``device``; a ConfigError naming ``where`` when
    the choice is unknown, spconv is missing, or spconv would run where it is wrong
    (CPU training; CPU with more than one thread: ``threads``, default the current setting)."""
    if name not in BACKENDS:
        raise ConfigError(f"{where}: unknown backend {name!r}; use one of {', '.join(BACKENDS)}")
    dev = torch.device(device)
    if name == "torch" or (name == "auto" and (dev.type != "cuda" or not available())):
        return "torch"
    if not available():
        raise ConfigError(f"{where}: 'spconv' is not installed here: {INSTALL}, or use backend 'torch'")
    problem = cpu_problem(dev, training, torch.get_num_threads() if threads is None else threads)
    if problem:
        raise ConfigError(f"{where}: backend 'spconv' refused: {problem}; use backend 'torch' (the default on CPU)")
    return "spconv"


def cpu_problem(device: torch.device, grad: bool, threads: int) -> str | None:
    """Why spconv must not run in this setting, or None where it is correct."""
    if device.type == "cuda":
        return None
    if device.type != "cpu":
        return f"spconv runs on CUDA or CPU, not on {device.type}"
    if grad:
        return "spconv's CPU build has no backward (it asserts CUDA), so it cannot train on CPU"
    if threads > 1:
        return (f"spconv's CPU build computes wrong results with more than one torch thread ({threads} now); "
                f"it is correct with threads: 1")
    return None


def _spconv() -> Any:
    try:
        return importlib.import_module("spconv.pytorch")
    except ImportError as e:
        raise SpconvUnsafeError(f"backend 'spconv' but spconv cannot be imported ({e}): {INSTALL}") from e


def conv(layer: _SparseConvBase, x: SparseTensor, subm: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(output coords (K', 4) int64, output feats (K', Cout)) of ``layer`` on ``x``, by spconv."""
    grad = torch.is_grad_enabled() and (x.feats.requires_grad or any(p.requires_grad for p in layer.parameters()))
    problem = cpu_problem(x.feats.device, grad, torch.get_num_threads())
    if problem:
        raise SpconvUnsafeError(f"{type(layer).__name__}: {problem}; use backend 'torch'")
    if _pointwise(layer):  # a matmul (spconv's own 1x1 path reads a KRSC weight as (Cin, Cout): wrong)
        w = layer.weight.reshape(layer.weight.shape[0], -1)
        out = x.feats @ w.t()
        return x.coords, out if layer.bias is None else out + layer.bias
    spc = _spconv()
    impl = _impl(spc, layer, subm)
    impl.train(layer.training)
    n = len(x.coords)
    if n == 0:  # spconv has no kernel for an empty input; the answer is an empty output
        out_coords = x.coords if subm else x.coords.new_zeros((0, 4))
        return out_coords, x.feats.new_zeros((0, layer.weight.shape[0]))
    st = spc.SparseConvTensor(x.feats.contiguous(), x.coords.to(torch.int32).contiguous(), list(x.spatial),
                              x.batch_size, indice_dict=x.maps.setdefault("spconv", {}))
    # nn.Conv3d layout (Cout, Cin, kx, ky, kz) -> spconv's KRSC (Cout, kx, ky, kz, Cin)
    params = {"weight": layer.weight.permute(0, 2, 3, 4, 1).contiguous()}
    if layer.bias is not None:
        params["bias"] = layer.bias
    out = torch.func.functional_call(impl, params, (st,))
    return out.indices.long(), out.features


def _pointwise(layer: _SparseConvBase) -> bool:
    """A 1 x 1 x 1 kernel with stride 1 and no padding: output sites = input sites."""
    return (layer.kernel == (1, 1, 1) and getattr(layer, "stride", (1, 1, 1)) == (1, 1, 1)
            and getattr(layer, "padding", (0, 0, 0)) == (0, 0, 0))


def _impl(spc: Any, layer: _SparseConvBase, subm: bool) -> torch.nn.Module:
    """The spconv module that computes ``layer`` (built once, on the meta device: its own
    parameters are placeholders, ``layer``'s are passed in on every call)."""
    impl = layer.__dict__.get("_spconv_impl")  # not a submodule: the state dict stays the backend's
    if impl is None:
        cout, cin = layer.weight.shape[:2]
        bias = layer.bias is not None
        with torch.device("meta"):
            if subm:
                impl = spc.SubMConv3d(cin, cout, list(layer.kernel), bias=bias, indice_key=f"subm{layer.kernel}")
            else:
                impl = spc.SparseConv3d(cin, cout, list(layer.kernel), list(layer.stride), list(layer.padding),
                                        bias=bias)
        shape = list(impl.weight.shape)
        if shape != [cout, *layer.kernel, cin]:
            raise SpconvUnsafeError(f"spconv's weight layout {shape} is not (Cout, kx, ky, kz, Cin) = "
                                    f"{[cout, *layer.kernel, cin]}: this spconv version is not supported")
        layer.__dict__["_spconv_impl"] = impl
    return impl
