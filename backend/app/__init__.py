"""The operator's app: runtime, REST API, control desk, the front door, the zenoh state bus, the 3D view."""
