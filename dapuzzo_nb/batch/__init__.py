"""batch step."""
