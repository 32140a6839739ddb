# The navigator on the study's synthetic scans (docs/results.md): trained on the eight seen
# scans' train episodes, evaluated on val_seen and on the two held-out scans (val_unseen), with
# F_sem from the study's pretrained encoder. The no-vision ablation is the same run with
# --set train_navigator.visual=none; python studies/navigation.py runs both, for training seeds 0
# and 1 (--set train_navigator.seed=1).
base: study.yaml
run:
  manifests: manifests/nav-synthetic
dataset:
  synthetic:
    episodes_per_scan: 192  # the study's scans (episodes are drawn last: same scans, same grids,
                            # so pretrain and encode are the study's, cached), eight times the episodes
train_navigator:
  visual: f_sem
  schedule:
    iterations: 2400
    batch_size: 32
    lr: 0.00025
    checkpoint_every: 100
    eval_every: 200
