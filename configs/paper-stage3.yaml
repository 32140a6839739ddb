# Stage 3 of the paper's schedule (§4.1, Fig. 4): the 3D navigator trained jointly with the RGB
# branch added, RGB features from the R2R release (ResNet-152 trained on Places365, §4.1), the RGB
# branch first distilled from the 3D one (§3.4: "3D + RGB*", Table 2 row 5). It starts from the
# stage-2 weights (configs/paper.yaml):
#   pipeline export navigator --config configs/paper.yaml --out models/navigator-stage2.safetensors
#   pipeline run --config configs/paper-stage3.yaml --data-root /data/matterport
# The voxel, query, pretraining and F_sem units are paper.yaml's (same keys: computed once).
base: paper.yaml
run:
  pipeline: vln3d.stages:paper_stage3_pipeline
  manifests: manifests/paper-stage3
rgb_features:
  tsv: data/ResNet-152-places365.tsv      # §4.1: ResNet-152 pretrained on Places365 (the R2R release)
  dim: 2048
train_navigator:
  visual: f_sem+rgb                       # §3.4: the 3D and RGB features together
  fusion: attention                       # §3.4: "the same attention operations to both ... average of them"
  init_weights: models/navigator-stage2.safetensors   # §4.1: stage 3 starts from stage 2
  schedule:
    distill_iterations: 100               # §3.4 RGB*: distil 3D into RGB first (iterations not in the paper)
