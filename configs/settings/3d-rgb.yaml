# The paper's setting "3D + RGB" alone (pipeline ablate runs all five from ../ablation.yaml):
#   pipeline run --config configs/settings/3d-rgb.yaml
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/3d-rgb
train_navigator:
  visual: f_sem+rgb
