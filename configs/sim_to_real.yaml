# Sim-to-real (bench/sim_to_real.py): trained only on the kitti-style synthetic world with
# per-drive domain randomisation (simulate.py --style kitti --randomise), never on a real label;
# evaluated on the 19 real KITTI frames of the sample data (bench/evaluate_real.py).
# KITTI labels only the camera's view: the region is 51.2 m ahead and 20 m to each side at 0.2 m
# (256 x 200 cells; the real-frame recall counts Cars 0 to 40 m ahead within 16 m, the AP those
# within 50 m). Car only, with its median KITTI label size as the anchor; GT sampling on. The
# detector is configs/model/cpu.yaml's; 4,000 steps are sized for about an hour on 2 idle cores
# (bench/sim_to_real.py prints the measured time per step).
# The shard paths are set by bench/sim_to_real.py.
data:
  train_shards: runs/sim_to_real/shards/shards/*.tar
  val_shards: null
  gt_database: runs/sim_to_real/shards/gt_database.parquet
  gt_database_split: null  # one shard set, split "all"
  transform:
    grid: {x_min_m: 0.0, x_max_m: 51.2, y_min_m: -20.0, y_max_m: 20.0, cell_size_m: 0.2}
    classes: [Car]
    anchor_sizes:
      Car: [3.88, 1.63, 1.5]
    ground: surface
    # prune anchors on non-ground points only: fewer anchors, faster steps (BENCHMARKS.md)
    anchor_prune: non_ground
  loader: {batch_size: 1, num_workers: 1, epoch_length: 500}
  augment:
    gt_samples: {Car: 15}
model:
  backbone: {widths: [16, 32, 64, 64], convs_per_stage: 1, feature_channels: 32,
             feature_stride: 2, crop_size: 7}
  rpn: {hidden: [64], crop_channels: 8, batch_size: 256, pre_nms_top_n: [2048, 1024],
        post_nms_top_n: [256, 128]}
  roi: {hidden: [128], batch_size: 128, score_threshold: 0.3}
  optimizer: {learning_rate: 0.002, lr_decay_steps: 1500, lr_decay_gamma: 0.5}
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 4000
  log_every_n_steps: 50
  default_root_dir: runs/sim_to_real/train
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 500
