"""Perception: finding objects in camera images."""
