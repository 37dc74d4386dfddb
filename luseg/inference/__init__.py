"""Inference forms of a trained model: the one precision list, BatchNorm folding, the fast path."""
