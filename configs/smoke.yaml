# CI smoke run: one scan end to end. Its lock files are committed under manifests/smoke.
base: default.yaml
run:
  manifests: manifests/smoke
dataset:
  scans: 1
  viewpoints: 6
