# The paper's / AVOD's detector: VGG-like encoder to a 32-channel map, 7x7 crops, 300 proposals.
model:
  backbone: {widths: [32, 64, 128, 256], convs_per_stage: 2, feature_channels: 32,
             feature_stride: 2, crop_size: 7}
  rpn: {hidden: [256, 256], batch_size: 512, pre_nms_top_n: [4096, 2048],
        post_nms_top_n: [1024, 300], nms_iou: 0.8}
  roi: {hidden: [256, 256], batch_size: 256, yaw_loss_weight: 1.0}
  optimizer: {learning_rate: 0.0001, lr_decay_steps: 30000, lr_decay_gamma: 0.8}
