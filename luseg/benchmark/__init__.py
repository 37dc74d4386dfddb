"""Measuring models: inference latency (`luseg bench`), training throughput, parameters, fast-path parity.

Modules in reading order: `synthetic` (random weights and batches), `params`, `measure` (timers, peak
memory, MACs), `bench_rows` (how rows read), `parity`, `bench` (`luseg bench`), `bench_train`.
"""
