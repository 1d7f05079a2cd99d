"""Control laws that turn a grid move into body velocities (pure; the executor calls them)."""
