# A narrower detector that trains at <= 1 s per step on 2 CPU cores (100 x 60 m at 0.2 m).
model:
  encoder_widths: [16, 32, 64, 64]
  encoder_convs_per_stage: 1
  feature_channels: 32
  feature_stride: 2
  crop_size: 7
  rpn_hidden: [64]
  rpn_crop_channels: 8
  rpn_batch_size: 256
  rpn_pre_nms_top_n: [2048, 1024]
  rpn_post_nms_top_n: [512, 300]
  roi_hidden: [128]
  roi_batch_size: 128
  learning_rate: 0.001
  lr_decay_steps: 30000
  lr_decay_gamma: 0.8
