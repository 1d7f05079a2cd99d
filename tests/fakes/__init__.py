"""Faithful fakes of the hardware, at the byte/pin level."""
