"""Robot backends behind one port (`RobotAdapter`), built by `open_robot`."""
