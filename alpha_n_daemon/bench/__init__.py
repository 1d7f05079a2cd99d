"""Benchmarks: speed and memory targets are checked here, as ratios against a baseline
measured in the same run, never by timed unit tests."""
