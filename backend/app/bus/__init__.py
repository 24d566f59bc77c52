"""The state bus on zenoh: the bus (`state_bus.py`), its faces (`face.py`), a command query's envelope
(`envelope.py`)."""
