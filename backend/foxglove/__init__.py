"""Sessions and live streams for Foxglove: MCAP export, and the Foxglove WebSocket protocol."""
