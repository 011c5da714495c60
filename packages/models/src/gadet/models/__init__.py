"""The two-stage ground-aware detector (paper, sections 3.2 to 3.4) in PyTorch Lightning."""
