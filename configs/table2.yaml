# Issue 31, item 4: the paper's Table 2 (3D, RGB, RGB*, 3D + RGB, 3D + RGB*, row 5 with 30
# actions) on the study's synthetic scans with every input learned from the training scans:
# labels from the learned segmenter (configs/segmenter.yaml, train_segmenter), F_sem from
# configs/fold.yaml's encoder pretrained on those labels, RGB view features from the learned
# backbone (train_backbone), the navigator schedule of configs/nav-synthetic.yaml (2400
# iterations). The learned models' paths come from their units, so run it through the study,
# which supplies segment.model_dir and rgb_extract.weights, the training seed and the manifests:
#   python studies/table2.py --seeds 0 1
# (pipeline ablate --config configs/table2.yaml --set segment.model_dir=DIR --set
#  rgb_extract.weights=FILE is the same run by hand.)
base: fold.yaml
run:
  pipeline: vln3d.stages:rgb_pipeline
  manifests: store/table2-manifests
segment:
  segmenter: hf
rgb_extract:
  backbone: resnet18
  view_width: 160
  view_height: 120
  input_size: 112         # as train_backbone.input_size in configs/segmenter.yaml
ablate:
  distill_iterations: 400
  out: out/table2
