trainer:
  accelerator: cpu
  devices: 1
  max_steps: 2000
  log_every_n_steps: 10
  val_check_interval: 500
  check_val_every_n_epoch: null
  default_root_dir: runs/train
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        every_n_train_steps: 100
