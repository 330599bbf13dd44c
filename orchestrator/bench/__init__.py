"""The simulator's bench floor: benches, frame synthesis and truth checks that run vision, the
tracker and the simulator side by side. Above every service; no service imports it."""
