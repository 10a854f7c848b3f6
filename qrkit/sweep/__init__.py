"""Multi-seed experiments: a spec of algorithms × seeds, run as cells here or on Ray, reported across seeds."""
