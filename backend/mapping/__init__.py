"""The world map: what the robot has perceived (objects, the target's surface, obstacles), in the odometry frame."""
