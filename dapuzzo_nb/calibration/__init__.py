"""calibration step."""
