# Real Matterport3D: pipeline run --config configs/matterport.yaml --data-root /data/matterport
# (the folder that holds v1/scans). Put Matterport3DSimulator's connectivity/ at
# <data-root>/connectivity, or point connectivity_dir at it.
base: default.yaml
run:
  manifests: manifests/matterport
dataset:
  source: matterport
  connectivity_dir: ""
project:
  stride: 2               # 5.9 M points (41 MB) per viewpoint instead of 23.6 M (165 MB)
