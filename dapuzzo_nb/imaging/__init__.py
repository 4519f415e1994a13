"""imaging step."""
