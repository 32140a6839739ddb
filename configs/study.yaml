# The region-query study of docs/results.md: ten synthetic scans, two of them held out (their
# episodes are also the synthetic val_unseen split). The pretrain section is the study's chosen
# design; python studies/region_query.py runs it and the other variants (--set overrides of this
# file) on the same held-out queries, with the baselines.
base: default.yaml
run:
  manifests: manifests/study
dataset:
  synthetic:
    scans: 10
    width: 160
    height: 128
pretrain:
  val_scans: [synth000008, synth000009]
  steps: 3000
  eval_every: 500
  lr: 0.001
  train_on: both
  dense_weight: 1.0
  dense_pos_weight: 3.0
  fsem_weight: 0.25
  baselines: true
  val_fraction: 0.2       # unused (val_scans), pinned: the defaults moved for the demo (issue 30)
  encoder:
    widths: [16, 32, 64, 128, 256]
  head:
    kind: box
    skip_stage: 2
    pool: noisy_or
    hidden: 512           # the attention head's MLP width: unused by the box head; 512 as in the recorded run
train_navigator:          # pinned: the defaults moved for the demo (issue 30)
  schedule:
    iterations: 60
