"""The grasp phase machine (search, approach, refine, reach, grasp, verify, lift) and its records."""
