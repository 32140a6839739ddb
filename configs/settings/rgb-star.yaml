# The paper's setting "RGB*" alone (pipeline ablate runs all six from ../ablation.yaml):
#   pipeline run --config configs/settings/rgb-star.yaml
# It starts from the 3D setting's weights (written by pipeline ablate, or by
# pipeline export navigator --out out/ablation/3d.safetensors after the 3D run).
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/rgb-star
train_navigator:
  visual: rgb
  init_weights: out/ablation/3d.safetensors
  schedule:
    distill_iterations: 100
