"""Robot backends behind one interface (`robot_adapters.interface.RobotAdapter`)."""
