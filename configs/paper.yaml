# 3DSR as the paper states it (Tan et al., IJCAI 2022). Each value cites the paper's section; where
# the paper is silent, the value of the work it says it follows (Recurrent VLN-BERT for the IL/RL
# balance and the reward, §3.3) or "not in the paper". docs/paper.md lists every point where the
# other configs depart from this one; tests/unit/test_paper_values.py checks it row by row.
#
# A GPU machine with Matterport3D, R2R and three local checkpoints (nothing is downloaded):
#   pipeline run --config configs/paper.yaml --data-root /data/matterport
# Without the segmenter checkpoint it stops before anything runs and names the folder to give.
# Stage 1 of the navigator schedule: configs/paper-stage1.yaml; stage 3 (3D + RGB*):
# configs/paper-stage3.yaml. Token positions (our extension): configs/paper-positions.yaml.
base: matterport.yaml
run:
  pipeline: vln3d.stages:paper_pipeline   # the default stages + evaluate_navigator (Table 1, the leaderboard)
  manifests: manifests/paper
segment:
  segmenter: hf                           # §3.1: "Swin Transformer trained on ADE20k with 150 classes"
  model_dir: models/upernet-swin-ade20k   # a local transformers checkpoint: config.json + weights
project:
  stride: 1                               # §3.1: every pixel is projected (matterport.yaml keeps 1 in 4)
  far_m: 12.0                             # not in the paper: no in-grid point is cut (corners lie <= 12 m away)
voxelize:                                 # §3.1: 0.125 m in x/y, 0.25 m in z, +-8 m and +-4 m: 128x128x32
  voxel_xy: 0.125
  voxel_z: 0.25
  half_extent_xy: 8.0
  half_extent_z: 4.0
  num_classes: 150                        # §3.1: 150 ADE20K classes
pretrain:
  steps: 20000                            # not in the paper
  batch_size: 8                           # not in the paper
  lr: 0.00004                             # §4.1: AdamW, learning rate 4e-5
  train_on: paper                         # §3.1: positives and negatives balanced per class
  # §4.1: the encoder is learned on scans the navigator is not scored on unseen: every scan of
  # R2R val_unseen (11) and test (18) is held out
  val_scans: [2azQ1b91cZZ, 8194nk5LbLH, EU6Fwq7SyZv, QUCTc6BB5sX, TbHJrupSAjP, X7HyMhZNoso, Z6MFQCViBuw,
              oLBMNvg9in8, pLe4wQe7qrG, x8F5xyUWy9e, zsNo4HB9uLZ,
              2t7WUuJeko7, 5ZKStnWn8Zo, ARNzJeq3xxb, RPmz2sHmrrY, UwV83HsGsw3, Vt2qJdWjCF2, WYY7iVyf5p8,
              YFuZgdQ5vWj, YVUC4YcDtcY, fzynW3qQPVF, gYvKGZ5eRqb, gxdoqLR6rwA, jtcxE69GiFV, pa4otMbVnkk,
              q9vSo1VnCiC, rqfALeAoiTq, wc2JMjhGNzB, yqstnuAEVhm]
  encoder:
    widths: [32, 64, 128, 256, 512]       # not in the paper (it names a sparse convolution network)
    out_channels: 2048                    # §3.1: F_sem is 2048 x 4 x 4
    out_xy: 4
  head:
    kind: attention                       # §3.1, Eqs. 1-3: q = MLP([box; W_c c]), Attn(q, F_sem), softmax
    dim: 2048                             # §3.1: "a concatenated 2048-d vector q"
    heads: 64                             # §4.1: 64 attention heads
    hidden: 1024                          # §4.1: hidden size 1024
encode_instructions:
  model_dir: models/bert-base-uncased     # §3.2: BERT; a local copy (config.json, weights, vocab)
  splits: [train, val_seen, val_unseen, test]
train_navigator:
  init_weights: models/navigator-stage1.safetensors   # §4.1 stage 1: configs/paper-stage1.yaml
  max_steps: 15                           # Table 2: 15 actions
  eval_max_steps: 15
  sentence: cls                           # §3.2: f_L*, the sentence feature ([CLS])
  model:
    hidden: 1024                          # §4.1: "a hidden size of 1024 for all hidden layers"
    text_dim: 768                         # bert-base
    visual_dim: 2048                      # §3.3: K^V, V^V = F_sem's 2048-d tokens
    positions: false                      # §3.3: the paper adds no token positions (on F_sem)
    view_angles: true                     # the RGB branch's views keep their angle features (EnvDrop's)
    critic_hidden: 1024                   # §4.1: "a hidden size of 1024 for all hidden layers"
  schedule:                               # §4.1 stage 2: R2R train
    iterations: 20000                     # not in the paper
    batch_size: 256                       # §4.1: batch size 256
    lr: 0.00001                           # §4.1: AdamW, 1e-5 in stage 2
    il_weight: 0.2                        # §3.3 -> Recurrent VLN-BERT's --mlWeight 0.2
    il_norm: episode                      # §3.3 -> VLN-BERT: IL summed per episode, / batch size
    rl: true                              # §3.3: IL + A2C
    eval_every: 1000
  rl:                                     # §3.3 -> Recurrent VLN-BERT (A2C as in RCM)
    discount: 0.9
    entropy: 0.01
    value: 0.5
    bootstrap: after_move                 # VLN-BERT: the critic after the final move
evaluate_navigator:                       # Table 1: val seen, val unseen and the test server's split
  splits: [val_seen, val_unseen, test]    # test has no goals: trajectories for the leaderboard, no scores
  max_steps: 15                           # Table 2; its row 6 evaluates the same weights with 30
