"""matching step."""
