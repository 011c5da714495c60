# KITTI object (camera field of view, as AVOD trains): the region in front of the car.
data:
  train_shards: runs/kitti_object/shards/shards/train-*.tar
  val_shards: runs/kitti_object/shards/shards/val-*.tar
  classes: [Car]
  anchor_sizes:
    Car: [3.9, 1.6, 1.56]
  x_range_m: [0.0, 70.0]
  y_range_m: [-40.0, 40.0]
  z_range_m: [-3.0, 3.0]
  cell_size_m: 0.1
  ground: surface
  ground_window_m: 2.0
  batch_size: 1
  num_workers: 2
  epoch_length: 3712
  gt_database: runs/kitti_object/shards/gt_database.parquet
  gt_samples: {Car: 15}
