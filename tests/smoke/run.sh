#!/usr/bin/env bash
# One scan end to end on a fresh store; then everything must be FRESH and the committed
# manifests (manifests/smoke/) byte-identical: a rerun on any machine produces no diff.
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
STORE=$(mktemp -d)/store
trap 'rm -rf "$(dirname "$STORE")"' EXIT
"$BIN/pipeline" run --config configs/smoke.yaml --store "$STORE"
"$BIN/pipeline" status --config configs/smoke.yaml --store "$STORE" --strict
"$BIN/pipeline" verify --config configs/smoke.yaml --store "$STORE"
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
echo "smoke: OK"
