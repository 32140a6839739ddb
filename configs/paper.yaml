# Paper-scale values (3DSR, IJCAI 2022) where the paper gives them; a GPU run on real
# Matterport3D: pipeline run --config configs/paper.yaml --data-root /data/matterport
base: matterport.yaml
run:
  manifests: manifests/paper
pretrain:
  steps: 20000
  batch_size: 8
  lr: 0.00004             # the paper's AdamW learning rate
  val_scans: [2azQ1b91cZZ, 8194nk5LbLH, EU6Fwq7SyZv, oLBMNvg9in8, pLe4wQe7qrG, QUCTc6BB5sX, TbHJrupSAjP, X7HyMhZNoso, x8F5xyUWy9e, Z6MFQCViBuw, zsNo4HB9uLZ]
  encoder:
    widths: [32, 64, 128, 256, 512]
  head:
    heads: 64             # the paper's 64 attention heads
    hidden: 1024
encode_instructions:
  model_dir: models/bert-base-uncased   # a local copy (config.json, weights, vocab); nothing is downloaded
train_navigator:
  init_weights: models/navigator-stage1.safetensors   # stage 1: configs/paper-stage1.yaml
  model:
    hidden: 1024          # the paper's hidden size
    text_dim: 768         # bert-base-uncased
  schedule:               # stage 2 of the paper's schedule: R2R train
    iterations: 20000
    batch_size: 256
    lr: 0.00001
    eval_every: 1000
