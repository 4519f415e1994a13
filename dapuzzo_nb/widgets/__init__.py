"""widgets step."""
