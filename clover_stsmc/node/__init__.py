"""The offboard node: link (MAVLink I/O), pose sources, missions, the flight state machine, the log."""
