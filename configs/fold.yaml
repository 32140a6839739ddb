# Issue 31, item 3: an F_sem that knows where things are (docs/encoder.md, "Fold"). The study's
# encoder and box head (configs/study.yaml) with one change: F_sem's last 1024 channels are the
# encoder's 1 m stage (stage 2, 16 x 16 x 4 cells), projected to 16 channels and folded
# space-to-depth into the 4 x 4 tokens; the deep projection fills the first 1024. F_sem keeps
# its shape (2048 x 4 x 4) and is the only path to the answer (no skip), so every region-query
# figure of this config is an F_sem-only figure, and the navigator reads the same tensor.
# The base is the navigation study's config (192 episodes per scan; the scans and grids are the
# study's), so both studies use this file:
#   python studies/region_query.py --only fold        # region queries, oracle labels
#   python studies/region_query.py --only fold-learned  # the same on the learned segmenter's labels
base: nav-synthetic.yaml
run:
  manifests: manifests/fold
pretrain:
  encoder:
    fold_stage: 2
    fold_channels: 16
  head:
    skip_stage: -1
  fsem_weight: 1.0        # unused without a skip: F_sem is the only path
