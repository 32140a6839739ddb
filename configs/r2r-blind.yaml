# The no-vision ablation on real R2R (docs/results.md): language + candidate angle features, visual
# input zeroed, trained on R2R train and evaluated on val_seen / val_unseen with the real graphs.
# Runs from the project root with the public data in ../shared/data:
#   pipeline run --config configs/r2r-blind.yaml
# or with the files from `pipeline download r2r --out DIR` (docs/data.md):
#   pipeline run --config configs/r2r-blind.yaml --set dataset.r2r_dir=DIR/r2r --set dataset.connectivity_dir=DIR/connectivity
run:
  pipeline: vln3d.stages:navigation_pipeline
  manifests: manifests/r2r-blind
dataset:
  connectivity_dir: ../shared/data/matterport/connectivity
  r2r_dir: ../shared/data/r2r
  splits: [train, val_seen, val_unseen]
encode_instructions:
  splits: [train, val_seen, val_unseen]
  max_tokens: 80
train_navigator:
  visual: none
  schedule:
    iterations: 1800
    batch_size: 64
    lr: 0.00025
    checkpoint_every: 100
    eval_every: 300
    eval_limit: 500
