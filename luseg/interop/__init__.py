"""Models in and out of the project: published checkpoints (import-weights) and ONNX export."""
