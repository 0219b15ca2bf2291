"""Micro-benchmarks (not tests): ``python -m benchmarks.speed.env_step`` times the GMDP env steps."""
