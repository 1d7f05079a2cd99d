"""Whole-daemon tests in the simulated world, on the virtual-time event loop."""
