"""The simulated Pepper: a pybullet world behind the robot-adapter interface."""
