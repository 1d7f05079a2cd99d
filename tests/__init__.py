"""Alpha-N test suite."""
