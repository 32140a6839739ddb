# Real Matterport3D with ground-truth perception: the house mesh's annotations (mapped to ADE20K
# classes) stand in for a learned segmenter. An upper bound on what perception can give the 3D
# branch, NOT comparable with the paper's numbers (its segmenter is learned, §3.1); every run's
# summary says so. The paper's setting: configs/matterport.yaml.
#   pipeline run --config configs/matterport-oracle.yaml --data-root /data/matterport
base: matterport.yaml
run:
  manifests: manifests/matterport-oracle
segment:
  segmenter: mesh
  model_dir: ""
