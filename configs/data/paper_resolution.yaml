# Stack after a data config: the paper's 0.1 m BEV cells (GPU).
data:
  transform:
    grid:
      cell_size_m: 0.1
