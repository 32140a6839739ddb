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
