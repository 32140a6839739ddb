# The paper's setting "3D + RGB" (Table 2 row 4) alone (pipeline ablate runs all six from ../ablation.yaml):
#   pipeline run --config configs/settings/3d-rgb.yaml
# Like row 5 it starts from the 3D setting's weights (written by pipeline ablate, or by
# pipeline export navigator --out out/ablation/3d.safetensors after the 3D run); its RGB branch
# starts from scratch. The two rows differ in that alone.
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/3d-rgb
train_navigator:
  visual: f_sem+rgb
  init_weights: out/ablation/3d.safetensors
