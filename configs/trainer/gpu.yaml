trainer:
  accelerator: gpu
  devices: 1
  precision: 32-true
  max_steps: 120000
  log_every_n_steps: 50
  val_check_interval: 5000
  check_val_every_n_epoch: null
  default_root_dir: runs/train
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 5000
