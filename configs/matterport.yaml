# Real Matterport3D: pipeline run --config configs/matterport.yaml --data-root /data/matterport
# (the folder that holds v1/scans). Put Matterport3DSimulator's connectivity/ at
# <data-root>/connectivity, or point connectivity_dir at it.
#
# Perception is a learned segmenter, as in the paper (§3.1), so results compare with its: a local
# transformers semantic-segmentation checkpoint with the 150 ADE20K classes at segment.model_dir
# (nothing is downloaded; without it the run stops before anything runs and names the folder).
# configs/matterport-oracle.yaml uses Matterport's annotated mesh instead: a ground-truth oracle,
# said so in its name and in every run's summary.
base: default.yaml
run:
  manifests: manifests/matterport
dataset:
  source: matterport
  connectivity_dir: ""
segment:
  segmenter: hf
  model_dir: models/segmenter-ade20k   # config.json + weights of a 150-class ADE20K model
pretrain:                 # the values before the demo's defaults moved (issue 30); paper.yaml sets its own
  steps: 100
  baselines: false
  val_fraction: 0.2
train_navigator:
  schedule:
    iterations: 60
project:
  stride: 2               # 5.9 M points (41 MB) per viewpoint instead of 23.6 M (165 MB)
