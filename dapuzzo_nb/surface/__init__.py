"""surface step."""
