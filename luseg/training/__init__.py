"""Training one run: the loop, checkpoints, the Stage I teacher, optimisers, reproducibility, interrupts."""
