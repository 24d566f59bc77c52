"""The simulated Pepper: a pybullet world behind the robot port, scenarios, ground truth."""
