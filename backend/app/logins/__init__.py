"""Who may read and command: the control desk (`control.py`), the login routes, the login throttle, token
strength, operator names."""
