"""The session-level pipeline layer: it opens session folders, resolves the user's choices (session files,
presets, "auto"), runs the steps on arrays and cameras, and writes results incrementally and safely.

The steps below it (camera … tracking) take arrays, cameras and options and return results; they never open a
session folder. The CLI (:mod:`dapuzzo_nb.cli`), the batch jobs and the notebooks call this layer.
"""

from dapuzzo_nb.pipeline.measure import SessionMeasurement, default_template, measure_session

__all__ = ["SessionMeasurement", "default_template", "measure_session"]
