# Stack after a data config: the uniplanar baseline of the paper's ablation (one RANSAC plane).
data:
  transform:
    ground: plane
