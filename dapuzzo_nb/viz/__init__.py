"""Visualisation helpers: PyVista scenes, matplotlib figures, progress."""
