# Stage 1 of the paper's navigator schedule: augmented instruction-path pairs (PREVALENT-style,
# in the R2R JSON format, as <r2r_dir>/R2R_prevalent_aug.json), lr 4e-5. Then:
#   pipeline export navigator --config configs/paper-stage1.yaml --out models/navigator-stage1.safetensors
#   pipeline run --config configs/paper.yaml      # stage 2 on R2R train, from those weights
base: paper.yaml
run:
  manifests: manifests/paper-stage1
encode_instructions:
  splits: [prevalent_aug, train, val_seen, val_unseen, test]
train_navigator:
  train_split: prevalent_aug
  init_weights: ""
  schedule:
    iterations: 100000
    lr: 0.00004
