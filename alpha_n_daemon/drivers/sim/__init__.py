"""The simulated robot: one world behind the same driver interfaces as the hardware."""
