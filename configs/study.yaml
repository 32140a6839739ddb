# The region-query study of docs/results.md: ten synthetic scans, two of them held out.
# python studies/region_query.py runs it (pretrain variants + baselines on the same held-out queries).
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
