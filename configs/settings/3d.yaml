# The paper's setting "3D" alone (pipeline ablate runs all six from ../ablation.yaml):
#   pipeline run --config configs/settings/3d.yaml
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/3d
train_navigator:
  visual: f_sem
