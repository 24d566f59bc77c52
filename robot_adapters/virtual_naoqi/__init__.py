"""A NAOqi endpoint hosted with libqi, backed by the simulated Pepper."""
