"""tracking step."""
