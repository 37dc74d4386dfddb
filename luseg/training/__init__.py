"""Training one run: the loop, checkpoints, the Stage I teacher, optimisers, weight averaging, reproducibility,
interrupts."""
