#!/usr/bin/env bash
# Every torch stage on a CUDA machine, as one script of under 10 minutes (from the repo root):
#   1. the spconv backend's layer tests on CUDA (pure-PyTorch and spconv forward + backward against
#      dense conv3d to 1e-4) and the backend choice (auto must pick spconv);
#   2. the device tests on CUDA: the seven torch stages under the device audit, now with real CUDA
#      tensors (tests/func/test_devices.py), the checkpoint and meta-device checks;
#   3. the seven torch stages end to end on CUDA (segment, rgb_extract, pretrain, encode,
#      encode_instructions, train_navigator, evaluate_navigator) on a synthetic scan with tiny
#      models: each unit's seconds and the device its run record names, against the same run on CPU;
#   4. the encoder on CUDA (pretrain / encode): ours, spconv and dense, forward + backward and forward;
#   5. segmentation images/s on CUDA per batch size (benchmarks/segment.py);
#   6. encode_instructions on CUDA: the frozen bert-base layers per batch of 256, fp32 (benchmarks/instructions.py);
#   7. train_navigator at paper.yaml's sizes on CUDA: s / iteration and peak memory, fp32 and bf16
#      (benchmarks/navigator_paper.py), the figures docs/paper.md's GPU rows wait for.
# Needs torch with CUDA, vln3d's dependencies and the R2R data (benchmarks/gpu_prepare.sh puts the
# missing wheels in .whl/ and ../shared/data's R2R and graphs in .gpu-data/, each under 64 MiB:
# carry both). spconv's steps are skipped when spconv is not importable.
# Usage: bash benchmarks/gpu_check.sh [--dry] [OUT_DIR]   (tables go to OUT_DIR, default out/)
#   --dry: the same steps on this machine's CPU at tiny sizes (what it prints, how long it takes).
set -euo pipefail
cd "$(dirname "$0")/.."
DRY=0
if [ "${1:-}" = "--dry" ]; then DRY=1; shift; fi
out="${1:-out}"
mkdir -p "$out"
export PYTHONPATH="src:tests/helpers${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
[ -d .gpu-data ] && export VLN3D_TEST_DATA="$PWD/.gpu-data"
PY=${PYTHON:-python3}
DEV=cuda; TINY=""
if [ "$DRY" = 1 ]; then
  DEV=cpu; TINY="--tiny"
  [ -z "${PYTHON:-}" ] && [ -x .venv/bin/python ] && PY=.venv/bin/python  # here: make's environment
  echo "gpu_check --dry: every step on the CPU at tiny sizes ($PY)"
fi
step() { echo; echo "== $*"; date +%T; }
SECONDS=0

step "1. spconv on $DEV"
if $PY -c "import spconv" 2>/dev/null && [ "$DRY" = 0 ]; then
  $PY - <<'EOF'
import torch, spconv
from vln3d.models.spconv_backend import resolve_backend
assert torch.cuda.is_available(), "no CUDA device"
print("torch", torch.__version__, "CUDA", torch.version.cuda, torch.cuda.get_device_name(), "spconv", spconv.__version__)
assert resolve_backend("auto", "cuda") == "spconv", "auto did not pick spconv on CUDA"
EOF
  $PY -m pytest -q -p no:cacheprovider -rs tests/unit/test_sparse_conv.py tests/unit/test_spconv_backend.py
else
  echo "skipped (no spconv, or --dry)"
fi

step "2. the device tests ($DEV)"
$PY -m pytest -q -p no:cacheprovider -rs tests/unit/test_device_audit.py tests/func/test_devices.py 2>&1 | tail -5

step "3. the seven torch stages end to end: $DEV against cpu"
$PY benchmarks/devices_e2e.py --device "$DEV" | tee "$out/stages-$DEV.md"

step "4. the encoder on $DEV"
if [ "$DRY" = 0 ]; then
  $PY benchmarks/encoder.py --device cuda --repeats 3 | tee "$out/encoder-cuda.md"
else
  echo "skipped with --dry (benchmarks/encoder.py takes minutes on a CPU)"
fi

step "5. segmentation on $DEV"
if [ "$DRY" = 0 ]; then
  $PY benchmarks/segment.py --device cuda --resolution 1280x1024 --repeats 3 | tee "$out/segment-cuda.md"
else
  $PY benchmarks/segment.py --device cpu --resolution 160x128 --repeats 1 | tail -4
fi

step "6. encode_instructions on $DEV"
$PY benchmarks/instructions.py --device "$DEV" --repeats 3 $TINY | tee "$out/instructions-$DEV.md"

step "7. train_navigator at paper.yaml's sizes on $DEV"
$PY benchmarks/navigator_paper.py --device "$DEV" --threads 1 --iters 2 --baseline "" --precision fp32 bf16 $TINY \
  | tee "$out/navigator-$DEV.md"
echo; echo "gpu_check: done in ${SECONDS} s"
