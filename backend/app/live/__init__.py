"""The app's live side: the runtime over the robot (`runtime.py`) and its parts of one job each — the robot link,
the typed feed, the feed loops, the frame recorder, session control, teleop, safety."""
