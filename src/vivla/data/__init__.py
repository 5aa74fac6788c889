"""Episode data: the on-disk store (LeRobot v3 layout), datasets, pairing, sources."""
