# Stack after a data config: the paper's 0.1 m BEV cells (GPU).
data:
  cell_size_m: 0.1
