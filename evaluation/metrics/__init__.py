"""Per-shape metrics of the featbench-1 protocol, one module per metric family."""
