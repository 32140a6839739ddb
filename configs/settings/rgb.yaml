# The paper's setting "RGB" alone (pipeline ablate runs all six from ../ablation.yaml):
#   pipeline run --config configs/settings/rgb.yaml
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/rgb
train_navigator:
  visual: rgb
