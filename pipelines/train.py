#!/usr/bin/env python
"""Train, validate, test or predict with the ground-aware detector (LightningCLI).

Usage:
    .venv/bin/python pipelines/train.py fit --config configs/demo.yaml
    .venv/bin/python pipelines/train.py fit --config configs/data/synthetic.yaml \
        --config configs/model/cpu.yaml --config configs/trainer/cpu.yaml
    .venv/bin/python pipelines/train.py fit --config configs/demo.yaml --ckpt_path last
    .venv/bin/python pipelines/train.py predict --config configs/demo.yaml \
        --ckpt_path runs/demo/checkpoints/last.ckpt --prediction_writer.output_dir runs/demo/pred
    .venv/bin/python pipelines/train.py fit --config configs/demo.yaml --print_config
"""

from gadet.models.cli import main

if __name__ == "__main__":
    main()
