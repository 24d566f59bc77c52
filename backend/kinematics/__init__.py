"""Pepper's kinematics: forward kinematics of any frame, camera poses, whole-body IK on placo."""
