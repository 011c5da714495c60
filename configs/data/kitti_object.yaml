# KITTI object (camera field of view, as AVOD trains): the region in front of the car.
data:
  train_shards: runs/kitti_object/shards/shards/train-*.tar
  val_shards: runs/kitti_object/shards/shards/val-*.tar
  transform:
    grid: {x_min_m: 0.0, x_max_m: 70.0, y_min_m: -40.0, y_max_m: 40.0, z_min_m: -3.0,
           z_max_m: 3.0, cell_size_m: 0.1}
    classes: [Car]
    anchor_sizes:
      Car: [3.9, 1.6, 1.56]
    ground: surface
    ground_window_m: 2.0
  loader: {batch_size: 1, num_workers: 2, epoch_length: 3712}
  augment:
    gt_samples: {Car: 15}
  gt_database: runs/kitti_object/shards/gt_database.parquet
