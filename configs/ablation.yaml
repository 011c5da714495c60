# bench/ablation.py: the paper's table-2 ablation (ground surface vs one RANSAC plane) on CPU.
# A 100 x 32 m 360-degree region at 0.2 m covers the hard bin (20 to 50 m) along the road; the
# demo's tiny detector; GT sampling, flips, rotations and scaling on for both variants. Only
# --data.transform.ground differs between the two runs. The shard paths are set by
# bench/ablation.py.
data:
  transform:
    grid: {x_min_m: -50.0, x_max_m: 50.0, y_min_m: -16.0, y_max_m: 16.0, cell_size_m: 0.2}
    classes: [Car]
    anchor_sizes:
      Car: [3.9, 1.6, 1.56]
    ground: surface
    ground_window_m: 3.0  # written out: the recorded results were trained with it
    anchor_prune: all  # as recorded in bench/results/ablation.json (AVOD's pruning)
  loader: {batch_size: 1, num_workers: 1, epoch_length: 100}
  augment:
    gt_samples: {Car: 10}
    rotation_max_rad: 0.17453292519943295  # 10 degrees
  gt_database_split: null
model:
  backbone: {widths: [16, 32, 32], convs_per_stage: 1, feature_channels: 16}
  rpn: {hidden: [64], batch_size: 128, pre_nms_top_n: [1024, 512], post_nms_top_n: [128, 64]}
  roi: {hidden: [64], batch_size: 64, score_threshold: 0.3}
  optimizer: {learning_rate: 0.003, lr_decay_steps: 700, lr_decay_gamma: 0.5}
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 1000
  log_every_n_steps: 10
  enable_progress_bar: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 100
