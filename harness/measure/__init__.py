"""Measurement: the benchmark, the refactor gate and the comparison with the TSID library."""
