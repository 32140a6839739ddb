# Stage 1 of the paper's navigator schedule (configs/paper-stage1.yaml) with RGB features in
# place of F_sem: the start of Table 2's rows 2 and 3 at the paper's scale, so that they differ
# from row 1 in the visual feature alone (configs/paper-ablation.yaml). Then:
#   pipeline export navigator --config configs/paper-stage1-rgb.yaml --out models/navigator-stage1-rgb.safetensors
base: paper-stage3.yaml                   # paper.yaml's values + the Places365 TSV
run:
  manifests: manifests/paper-stage1-rgb
encode_instructions:
  splits: [prevalent_aug, train, val_seen, val_unseen, test]
train_navigator:
  visual: rgb                             # §4.3 row 2: "typical panoramic RGB features"
  train_split: prevalent_aug              # as paper-stage1.yaml
  init_weights: ""
  schedule:
    iterations: 100000
    lr: 0.00004
    distill_iterations: 0
