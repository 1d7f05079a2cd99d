"""Hardware drivers behind small interfaces (see base.py); sim/ holds the simulated world."""
