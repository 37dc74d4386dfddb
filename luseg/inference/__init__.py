"""Inference forms of a trained model: the one precision list, BatchNorm folding, the fast path.

Modules in reading order: `trace` (what one forward does), `fold` (BatchNorm folding), `fast` (the torch
fast path), `onnx`, `onnx_int8`, `ort_form` (ONNX Runtime forms), `agreement` (the parity targets),
`cpu_forms` (the forms `fast` can take on a CPU), `choice_cache` and `choice` (the measured choice among
them), `precision` (the one precision list, and how each precision is prepared).
"""
