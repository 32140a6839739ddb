# The paper's setting "RGB*" (Table 2 row 3) alone (pipeline ablate runs all six from ../ablation.yaml):
#   pipeline run --config configs/settings/rgb-star.yaml
# It starts as row 2 ("RGB") does (from scratch here) and first distils its RGB branch from the 3D
# setting's trained weights (written by pipeline ablate, or by
# pipeline export navigator --out out/ablation/3d.safetensors after the 3D run), read with their
# own language layer; the two rows differ in that alone.
base: ../ablation.yaml
run:
  manifests: store/ablation-manifests/rgb-star
train_navigator:
  visual: rgb
  teacher_weights: out/ablation/3d.safetensors
  schedule:
    distill_iterations: 100
