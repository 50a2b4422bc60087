"""Benchmark helpers: the machine-speed index and the bag-reading benchmark."""
