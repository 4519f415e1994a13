"""tracking step: surface tracking through the sequence (thesis chapter 7), the trajectory table, trajectory
filters and key-points (docs/tracking.md)."""
