#!/usr/bin/env bash
# The checks of the spconv backend that need a CUDA machine, as one script (from the repo root):
#   1. the layer tests on CUDA: pure-PyTorch and spconv forward + backward against dense conv3d
#      to 1e-4 (tests/unit/test_sparse_conv.py's torch-cuda and spconv-cuda cases);
#   2. the backend choice on that machine (auto must pick spconv) and the CPU adapter tests;
#   3. the encoder benchmark on CUDA: ours, spconv and dense, forward + backward and forward;
#   4. segmentation images/s on CUDA per batch size (benchmarks/segment.py).
# Needs torch with CUDA and spconv's build for that CUDA importable (e.g. pip install spconv-cu126),
# plus vln3d's test dependencies; vln3d itself is taken from src/ when it is not installed.
# Usage: bash benchmarks/gpu_check.sh [OUT_DIR]     (the benchmark's tables go to OUT_DIR/encoder-cuda.md)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-out}"
mkdir -p "$out"
export PYTHONPATH="src${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
python3 - <<'EOF'
import torch, spconv
from vln3d.models.spconv_backend import resolve_backend
assert torch.cuda.is_available(), "no CUDA device"
print("torch", torch.__version__, "CUDA", torch.version.cuda, torch.cuda.get_device_name(), "spconv", spconv.__version__)
assert resolve_backend("auto", "cuda") == "spconv", "auto did not pick spconv on CUDA"
EOF
python3 -m pytest -q -p no:cacheprovider -rs tests/unit/test_sparse_conv.py tests/unit/test_spconv_backend.py
python3 benchmarks/encoder.py --device cuda --repeats 5 | tee "$out/encoder-cuda.md"
# 4. learned segmentation on CUDA (issue 19, item 5): images/s per batch size through segment's
#    transformers path, tiny random models (the real Swin/UperNet's cost: benchmarks/full_resolution.py)
python3 benchmarks/segment.py --device cuda --resolution 1280x1024 --repeats 5 | tee "$out/segment-cuda.md"
