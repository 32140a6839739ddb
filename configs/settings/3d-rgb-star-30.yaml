# Table 2 row 6†: row 5's ("3D + RGB*") trained weights evaluated with 30 actions instead of 15.
# evaluate_navigator is a step of its own, so this retrains nothing (pipeline ablate runs all six):
#   pipeline run --config configs/settings/3d-rgb-star-30.yaml --stage evaluate_navigator
base: 3d-rgb-star.yaml
run:
  manifests: store/ablation-manifests/3d-rgb-star-30
evaluate_navigator:
  max_steps: 30
