"""acquisition step."""
