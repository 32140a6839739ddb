# CI smoke run: one small synthetic scan end to end. Its lock files are committed under
# manifests/smoke; `make smoke` fails when a run changes them.
base: default.yaml
run:
  manifests: manifests/smoke
dataset:
  synthetic:
    width: 160
    height: 128
    episodes_per_scan: 8
