"""What a run record says about the CPU code paths that produced it.

Two machines' manifests can differ only in machine-dependent values (torch's float kernels);
these fields say which instruction sets each run used, so ``pipeline inspect`` explains a
difference: the CPU model and its SIMD flags, the ISA torch dispatched to, numpy's dispatched
SIMD targets, the target numba compiled the ray caster and kernels for, OpenBLAS's kernel, and
any switch that forces another code path (the ones CI sets to prove the portable stages are).
"""

from __future__ import annotations

import functools
import os
import sys

# Environment switches that select CPU code paths (set by CI's second smoke run; ATen's and
# oneDNN's caps also by a user who reproduces float training recorded on another CPU:
# docs/engine.md, "Float stages on another CPU").
SWITCHES = ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_CBWR",
            "MKL_ENABLE_INSTRUCTIONS", "NUMBA_CPU_NAME", "NUMBA_NUM_THREADS", "JSIMD_FORCENONE", "OPENBLAS_CORETYPE",
            "OMP_NUM_THREADS")
_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "amx_tile")


@functools.lru_cache(maxsize=1)
def _proc_cpu() -> tuple[str, str]:
    model, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and not model:
                    model = value.strip()
                elif key == "flags" and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return model, " ".join(f for f in _FLAGS if f in flags)


def cpu_environment() -> dict[str, str]:
    """The ``env`` fields of a run record that name the CPU and the code paths in use."""
    model, flags = _proc_cpu()
    env = {"cpu": model or os.uname().machine, "cpu_flags": flags, "cpu_count": str(os.cpu_count())}
    np_mod = sys.modules.get("numpy")
    if np_mod is not None:
        try:
            from numpy._core import _multiarray_umath as umath

            found = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
            env["isa_numpy"] = " ".join(umath.__cpu_baseline__ + found)
        except (ImportError, AttributeError):
            pass
    torch = sys.modules.get("torch")
    if torch is not None:
        env["isa_torch"] = str(torch.backends.cpu.get_cpu_capability())
        env["torch_threads"] = str(torch.get_num_threads())
    if "numba" in sys.modules:
        import llvmlite.binding as llvm
        from numba.core import config

        env["isa_numba"] = config.CPU_NAME or llvm.get_host_cpu_name()
        env["numba_threads"] = str(config.NUMBA_NUM_THREADS)
    blas = _blas()
    if blas:
        env["blas"] = blas
    switches = " ".join(f"{k}={os.environ[k]}" for k in SWITCHES if k in os.environ)
    if switches:
        env["cpu_switches"] = switches
    return env


def _blas() -> str:
    if "numpy" not in sys.modules:
        return ""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return ""
    return "; ".join(f"{i.get('internal_api')} {i.get('version')} {i.get('architecture', '')}".strip()
                     for i in threadpool_info() if i.get("user_api") == "blas")
