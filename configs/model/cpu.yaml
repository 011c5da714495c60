# A narrower detector that trains at <= 1 s per step on 2 CPU cores (100 x 60 m at 0.2 m).
model:
  backbone: {widths: [16, 32, 64, 64], convs_per_stage: 1, feature_channels: 32,
             feature_stride: 2, crop_size: 7}
  rpn: {hidden: [64], crop_channels: 8, batch_size: 256, pre_nms_top_n: [2048, 1024],
        post_nms_top_n: [512, 300]}
  roi: {hidden: [128], batch_size: 128}
  optimizer: {learning_rate: 0.001, lr_decay_steps: 30000, lr_decay_gamma: 0.8}
