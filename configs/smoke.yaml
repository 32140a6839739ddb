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
pretrain:
  steps: 10
  val_fraction: 0.2       # the values before the demo's defaults moved (issue 30): the same units
  baselines: false
  eval_every: 5
  checkpoint_every: 5
train_navigator:
  schedule:
    iterations: 4
    batch_size: 8
    eval_every: 2
    checkpoint_every: 2
