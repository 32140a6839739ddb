# The engine's own four-stage example pipeline on synthetic partitions (no data needed).
run:
  pipeline: vln3d.examples.engine_demo:engine_demo
  manifests: manifests/engine-demo
dataset:
  scans: 2
  viewpoints: 12
