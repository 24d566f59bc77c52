"""Perception chosen by configuration: detectors, confirmed looks, depth estimators, the table edge."""
