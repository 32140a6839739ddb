#!/usr/bin/env bash
# One scan end to end, three times, each on a fresh store (docs/engine.md, "Portability"):
#  1. as this machine runs it: everything FRESH after, the store verifies (every unit recomputed
#     and compared with its record: byte for byte on one machine), the committed
#     manifests (manifests/smoke/) unchanged and the training metrics within tolerance of
#     tests/smoke/metrics.json. The manifests hold every bit-portable digest and write
#     "machine-dependent" for float training's, so they are the same on any x86-64 CPU;
#  2. with other CPU code paths forced (numpy, numba and OpenBLAS baseline kernels, libjpeg-turbo
#     without SIMD, torch's default ISA, one thread): the same manifests, byte for byte, and
#     metrics within tolerance: what another CPU would see;
#  3. as run 1 again: the store's full lock files (every digest, <store>/manifests/) identical to
#     run 1's: on one machine even float training is bit-for-bit deterministic;
#  4. another machine with a remote cache (docs/remote.md): run 1's store pushed to a folder
#     remote, then an empty store reads through it, recomputing a quarter of what it takes before
#     trusting it (--check): it computes nothing else, is FRESH without the remote, verifies, and
#     writes the committed manifests byte for byte;
#  5. a forged train_navigator record in run 1's store (its metrics' SR edited) passes the
#     objects' hashes but not `verify --recompute`, which sets it aside (status: MISSING).
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
run() { "$BIN/pipeline" run --config configs/smoke.yaml "$@"; }

echo "smoke 1/4: this machine's code paths"
run --store "$TMP/a"
"$BIN/pipeline" status --config configs/smoke.yaml --store "$TMP/a" --strict
"$BIN/pipeline" verify --config configs/smoke.yaml --store "$TMP/a" --recompute 1.0 --seed 0 --quiet
if ! git diff --exit-code -- manifests/smoke; then
  echo "smoke: the manifests changed; rerun 'make smoke' and commit manifests/smoke if intended" >&2
  exit 1
fi
untracked=$(git status --porcelain --untracked-files=all -- manifests/smoke)
if [ -n "$untracked" ]; then
  echo "smoke: new manifests are not committed:" >&2
  echo "$untracked" >&2
  exit 1
fi
"$BIN/python" tests/smoke/metrics.py --store "$TMP/a"

echo "smoke 2/4: other CPU code paths forced"
dispatch=$("$BIN/python" -c "from numpy._core._multiarray_umath import __cpu_dispatch__ as d; print(' '.join(d))")
env NPY_DISABLE_CPU_FEATURES="$dispatch" ATEN_CPU_CAPABILITY=default NUMBA_CPU_NAME=generic NUMBA_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 JSIMD_FORCENONE=1 OPENBLAS_CORETYPE=Prescott \
    "$BIN/pipeline" run --config configs/smoke.yaml --store "$TMP/b" --manifests "$TMP/manifests-b"
if ! diff -r manifests/smoke "$TMP/manifests-b"; then
  echo "smoke: with other CPU code paths the manifests differ (above): a stored byte depends on the CPU" >&2
  exit 1
fi
"$BIN/python" tests/smoke/metrics.py --store "$TMP/b"

echo "smoke 3/4: a rerun on this machine is byte-identical"
run --store "$TMP/c"
if ! diff -r "$TMP/a/manifests" "$TMP/c/manifests"; then
  echo "smoke: two fresh stores on this machine differ (above): a stage is not deterministic" >&2
  exit 1
fi
echo "smoke 4/4: an empty store reads through a remote cache that run 1 pushed to"
"$BIN/pipeline" push --config configs/smoke.yaml --store "$TMP/a" --remote "$TMP/remote" --quiet
"$BIN/pipeline" run --config configs/smoke.yaml --store "$TMP/d" --manifests "$TMP/manifests-d" \
    --remote "$TMP/remote" --check 0.25 --quiet --json > "$TMP/readthrough.json"
"$BIN/python" - "$TMP/readthrough.json" <<'PY'
import json, sys
rep = json.load(open(sys.argv[1]))
bad = [s for s in rep["stages"] if s["ran"] or s["remote"] != s["partitions"]]
wrong = [c for c in rep["checked"] if not c.startswith("match")]
if not rep["ok"] or bad or wrong or not rep["checked"]:
    sys.exit(f"smoke: reading through the remote computed something, took less than every unit, or a unit "
             f"checked by recomputing it differs: {bad} {wrong}")
print(f"read through: {sum(s['remote'] for s in rep['stages'])} units from the remote, none computed; "
      f"{len(rep['checked'])} of them recomputed (--check 0.25), each as recorded")
PY
if ! diff -r manifests/smoke "$TMP/manifests-d"; then
  echo "smoke: the store that read through the remote wrote other manifests (above)" >&2
  exit 1
fi
"$BIN/pipeline" status --config configs/smoke.yaml --store "$TMP/d" --manifests "$TMP/manifests-d" --strict
"$BIN/pipeline" verify --config configs/smoke.yaml --store "$TMP/d" --manifests "$TMP/manifests-d"
echo "smoke: a forged metrics record (SR 0.99) in store 1 is found by recomputing it, and set aside"
"$BIN/python" tests/smoke/forge.py --store "$TMP/a"
if "$BIN/pipeline" verify --config configs/smoke.yaml --store "$TMP/a" --recompute 1 --stage train_navigator \
    --quiet > "$TMP/forged.out"; then
  echo "smoke: verify --recompute did not find the forged train_navigator record" >&2
  exit 1
fi
grep -q "WRONG   train_navigator@\*" "$TMP/forged.out"
"$BIN/pipeline" status --config configs/smoke.yaml --store "$TMP/a" | grep -q "train_navigator .* MISSING"
echo "smoke: OK"
