"""The daemon's runtime: event loop (real or virtual time), channels, workers, supervisor."""
