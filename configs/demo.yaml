# The CPU demo (pipelines/demo.py): an 80 x 32 m 360-degree region at 0.2 m, so that the paper's
# hard bin (20 to 50 m) is there out to 40 m along the road; Car only, a tiny detector, 500 steps
# (about 5 minutes on 2 idle cores). The shard paths are set by pipelines/demo.py.
data:
  train_shards: runs/demo/shards/shards/train-*.tar
  val_shards: runs/demo/shards/shards/val-*.tar
  predict_shards: runs/demo/shards/shards/val-*.tar
  transform:
    grid: {x_min_m: -40.0, x_max_m: 40.0, y_min_m: -16.0, y_max_m: 16.0, cell_size_m: 0.2}
    classes: [Car]
    anchor_sizes:
      Car: [3.9, 1.6, 1.56]
    ground: surface
    ground_window_m: 3.0  # written out: the recorded results were trained with it
    # prune anchors on non-ground points only: 2.4x fewer anchors for the RPN on 360-degree
    # frames, faster steps, and higher AP in the same 500 steps (BENCHMARKS.md, make demo)
    anchor_prune: non_ground
  loader: {batch_size: 1, num_workers: 1, epoch_length: 50}
  augment: null
model:
  backbone: {widths: [16, 32, 32], convs_per_stage: 1, feature_channels: 16}
  rpn: {hidden: [64], batch_size: 128, pre_nms_top_n: [1024, 512], post_nms_top_n: [128, 64]}
  roi: {hidden: [64], batch_size: 64, score_threshold: 0.3}
  optimizer: {learning_rate: 0.003}
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 500
  log_every_n_steps: 10
  default_root_dir: runs/demo
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 50
