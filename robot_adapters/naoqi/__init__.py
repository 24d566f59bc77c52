"""A real Pepper through libqi: NAOqi 2.5 (tcp://IP:9559) or 2.9 (tcps://IP:9503 and a password)."""
