# The paper's / AVOD's detector: VGG-like encoder to a 32-channel map, 7x7 crops, 300 proposals.
model:
  encoder_widths: [32, 64, 128, 256]
  encoder_convs_per_stage: 2
  feature_channels: 32
  feature_stride: 2
  crop_size: 7
  rpn_hidden: [256, 256]
  rpn_batch_size: 512
  rpn_pre_nms_top_n: [4096, 2048]
  rpn_post_nms_top_n: [1024, 300]
  rpn_nms_iou: 0.8
  roi_hidden: [256, 256]
  roi_batch_size: 256
  yaw_loss_weight: 1.0
  learning_rate: 0.0001
  lr_decay_steps: 30000
  lr_decay_gamma: 0.8
