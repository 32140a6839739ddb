# The paper's Table 2 (§4.3) at its scale: `pipeline ablate` runs six rows on paper.yaml's values,
# RGB from the R2R release's Places365 TSV (§4.1), fusion as the paper's (§3.4: one navigator,
# the same attention operations on both features, averaged). Each row differs from the row it is
# compared with in one thing (src/vln3d/experiments/ablate.py): rows 1 and 2 only in the visual
# feature (each from its own stage 1), rows 2 and 3 only in distillation (row 3 from row 2's
# start, distilled from row 1), rows 4 and 5 only in the RGB branch's start (both continue row 1),
# row 6 is row 5 evaluated with 30 actions.
#   pipeline run --config configs/paper-stage1.yaml      ; pipeline export navigator ... --out models/navigator-stage1.safetensors
#   pipeline run --config configs/paper-stage1-rgb.yaml  ; pipeline export navigator ... --out models/navigator-stage1-rgb.safetensors
#   pipeline ablate --config configs/paper-ablation.yaml --data-root /data/matterport
# The perception, pretraining and F_sem units are paper.yaml's (the same keys: computed once).
base: paper-stage3.yaml
run:
  manifests: manifests/paper-ablation     # one folder per row below this
train_navigator:
  fusion: attention                       # §3.4 (rows 4-6; rows 1-3 have one branch)
  init_weights: models/navigator-stage1.safetensors   # row 1 starts as paper.yaml's stage 2 does
ablate:
  distill_iterations: 100                 # §3.4 RGB*: as paper-stage3.yaml (iterations not in the paper)
  rgb_init: models/navigator-stage1-rgb.safetensors   # rows 2-3: stage 1 with RGB features
  out: out/paper-ablation
