# The embedded default, written out: `pipeline run` with no --config uses these same values.
run:
  pipeline: vln3d.stages:default_pipeline
  manifests: manifests
  jobs: 1
dataset:
  scans: 2
  viewpoints: 12
  seed: 0
scatter:
  points: 20000
  classes: 12
  radius_m: 6.0
  seed: 0
grid:
  cell_m: 0.5
scan_histogram:
  classes: 12
report:
  top: 3
