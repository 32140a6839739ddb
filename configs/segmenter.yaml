# Issue 31, items 1 and 2: a segmenter and an RGB backbone learned from the study's own scans
# instead of ADE20K and ImageNet checkpoints.
# The study's 10 synthetic scans (the dataset of configs/study.yaml, the same values): the mesh
# oracle's labels of synth000000-07 teach a SegFormer-B0 (random initialisation), scored on
# synth000008-09 (per-class IoU, mIoU). Its own pipeline, so only its stages' sections; cameras
# and segment as the study's, so a store that ran the study reuses their units.
#   pipeline run --config configs/segmenter.yaml
#   pipeline export segmenter --config configs/segmenter.yaml --out models/segmenter-synthetic
# then a config with  segment.segmenter: hf  and  segment.model_dir: models/segmenter-synthetic
# runs the 3D branch on learned labels; and (python studies/backbone.py)
#   pipeline export backbone --config configs/segmenter.yaml --out models/backbone-synthetic.safetensors
# gives rgb_extract.weights (backbone resnet18, input_size 112) for the RGB branch.
run:
  pipeline: vln3d.stages:segmenter_pipeline
  manifests: manifests/segmenter
dataset:
  synthetic:
    scans: 10
    width: 160
    height: 128
train_segmenter:
  val_scans: [synth000008, synth000009]
  steps: 1500
  batch_size: 8
  eval_every: 250
train_backbone:
  val_scans: [synth000008, synth000009]
  backbone: resnet18
  input_size: 112         # as configs/ablation.yaml's rgb_extract.input_size
  steps: 800
  batch_size: 24
  eval_every: 200
