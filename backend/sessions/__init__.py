"""Every grasp session in SQLite (WAL), with its phases, events and key frames."""
