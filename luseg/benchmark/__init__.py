"""Measuring models: inference latency (`luseg bench`), training throughput, parameters, fast-path parity."""
