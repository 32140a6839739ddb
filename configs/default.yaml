# The embedded default, written out: `pipeline run` with no --config uses these same values
# (tests/unit/test_configs_dir.py keeps the two equal).
run:
  pipeline: vln3d.stages:default_pipeline
  manifests: manifests
  jobs: 1
dataset:
  source: auto            # synthetic unless --data-root is given
  scans: []               # default: every scan with a graph and a scan folder
  connectivity_dir: ""    # default: <data-root>/connectivity
  r2r_dir: ""             # R2R_<split>.json; default: <data-root>/r2r
  synthetic:
    scans: 1
    seed: 0
    width: 320            # real Matterport3D: 1280 x 1024
    height: 256
    rooms_min: 5
    rooms_max: 7
    viewpoint_spacing_m: 1.6
    episodes_per_scan: 24
    depth_noise: 0.0
    depth_holes: 0.0
    rgb_noise: 0.0
    lighting: 0.0
cameras:
  decode_images: true
  max_offset_m: 0.05
segment:
  segmenter: mesh         # mesh: ground truth from house_segmentations | hf: a local transformers model
  mapping_table: ""       # "" = the shipped table (configs/mappings/ links to it), or your own file
  model_dir: ""           # hf: folder with config.json + weights (150 ADE20K classes)
  batch_size: 6
  device: auto
  mcap: true
  mcap_max_width: 640
project:
  near_m: 0.1
  far_m: 10.0
  stride: 1
voxelize:
  voxel_xy: 0.125
  voxel_z: 0.25
  half_extent_xy: 8.0
  half_extent_z: 4.0
  num_classes: 150
sample_queries:
  seed: 0
  boxes: 64
  min_cells: [4, 4, 2]
  max_cells: [48, 48, 16]
  matched_per_class: 8
  tries: 64
  num_classes: 150
pretrain:
  seed: 0
  steps: 100              # a CPU demo; configs/paper.yaml trains for real
  batch_size: 4
  queries_per_viewpoint: 64
  lr: 0.001
  weight_decay: 0.01
  train_on: paper         # paper | matched | both
  val_fraction: 0.2       # held-out viewpoints (by hash) when val_scans is empty
  val_scans: []
  checkpoint_every: 50
  eval_every: 50
  augment: true
  augmentation:
    rotate_deg: 180.0
    scale: [0.9, 1.1]
    translate_cells: 4.0
    noise_cells: 0.25
    drop: 0.0
    spurious: 0.0
    num_classes: 150
  encoder:
    in_channels: 150
    widths: [16, 32, 64, 64, 128]
    out_channels: 2048    # F_sem = 2048 x 4 x 4, as in the paper
    grid: [128, 128, 32]
    out_xy: 4
  head:
    dim: 2048
    heads: 64
    class_dim: 64
    hidden: 256
    fourier: 0
    num_classes: 150
  threads: 1              # bit-reproducible weights; 0 = all cores (faster, last bits may differ)
encode:
  batch_size: 8
  device: auto
  threads: 1
