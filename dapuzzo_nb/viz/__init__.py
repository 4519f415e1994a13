"""viz step."""
