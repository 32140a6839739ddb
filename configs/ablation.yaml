# The paper's Table 2 (3D, RGB, RGB*, 3D + RGB, 3D + RGB*, and row 5 with 30 actions) at smoke
# scale on the study's synthetic scans (docs/results.md section 3):
#   pipeline init-backbone --name resnet18 --seed 0 --out out/backbones/resnet18-seed0.safetensors
#   pipeline ablate --config configs/ablation.yaml
# The RGB backbone is randomly initialised: no ImageNet weights can be fetched here. It stays as the
# named control; configs/table2.yaml is Table 2 with a backbone learned from the training scans
# (train_backbone, docs/perception.md) and every other input learned too. With real data,
# point rgb_extract at torchvision's resnet152 checkpoint (backbone: resnet152, weights: FILE), or
# import the R2R release TSV instead (run.pipeline: vln3d.stages:rgb_tsv_pipeline).
base: nav-synthetic.yaml
run:
  pipeline: vln3d.stages:rgb_pipeline
  manifests: store/ablation-manifests   # one folder per setting below this
dataset:
  synthetic:
    episodes_per_scan: 96   # as recorded in docs/results.md section 3 (nav-synthetic now draws 192)
rgb_extract:
  backbone: resnet18
  weights: out/backbones/resnet18-seed0.safetensors
  view_width: 160
  view_height: 120
  input_size: 112
train_navigator:
  schedule:
    iterations: 300
    checkpoint_every: 100
    eval_every: 100
ablate:
  distill_iterations: 100
  out: out/ablation
