"""REST routes, one topic per module, each with its own ``router``."""
