# Stack after configs/trainer/cpu.yaml: 2 CPU processes with gloo.
trainer:
  accelerator: cpu
  devices: 2
  strategy: ddp
