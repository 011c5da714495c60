# Synthetic 360-degree drives built with pipelines/simulate.py + pipelines/build_shards.py.
# The docs/design.md region of interest (100 x 60 m) at the CPU resolution of 0.2 m;
# stack configs/data/paper_resolution.yaml for the paper's 0.1 m.
data:
  train_shards: runs/synthetic/shards/shards/train-*.tar
  val_shards: runs/synthetic/shards/shards/val-*.tar
  transform:
    grid: {x_min_m: -50.0, x_max_m: 50.0, y_min_m: -30.0, y_max_m: 30.0, z_min_m: -3.0,
           z_max_m: 3.0, cell_size_m: 0.2}
    classes: [Car, Pedestrian, Cyclist]
    anchor_sizes:
      Car: [3.9, 1.6, 1.56]
      Pedestrian: [0.8, 0.6, 1.73]
      Cyclist: [1.76, 0.6, 1.73]
    ground: surface
    ground_window_m: 2.0
    anchor_stride_m: 0.5
    anchor_min_points: 1
  loader: {batch_size: 2, num_workers: 2, epoch_length: 500}
  augment:
    gt_samples: {Car: 15, Pedestrian: 10, Cyclist: 10}
  gt_database: runs/synthetic/shards/gt_database.parquet
