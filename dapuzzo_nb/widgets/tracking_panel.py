"""Tracking panel: the choices of ``dapuzzo track`` as a form, a Run button with a progress bar, and the table
7.3 columns of the result (thesis 7.2.1, 7.5.3, table C.2).

Thin over :func:`dapuzzo_nb.pipeline.track.track_session`. Every control is a field of :attr:`TrackingPanel.
options` (the same names as the function's keywords) and can be given to the constructor or read from a JSON
file (:meth:`TrackingPanel.load`), so a notebook runs unattended: :meth:`TrackingPanel.run` is the button.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import write_text_atomic
from dapuzzo_nb.pipeline.track import TrackSummary, track_session
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.options import MODES, track_preset_names

#: the panel's fields and their defaults (None: the preset's / the session's)
FIELDS = {
    "preset": "walking",
    "mode": None,
    "measure_every": None,
    "step": None,
    "frames": None,
    "template": None,
    "cloud": None,
}


class TrackingPanel:
    """The tracking of ``session`` into ``out`` (.parquet / .csv) with the options :data:`FIELDS`."""

    def __init__(self, session, out, **options):
        self.session = session if isinstance(session, Session) else Session.open(session)
        self.out = Path(out)
        unknown = set(options) - set(FIELDS)
        if unknown:
            raise InputError(f"TrackingPanel: unknown option(s) {', '.join(sorted(unknown))}; use {', '.join(FIELDS)}")
        self.options = {**FIELDS, **options}
        self._check()
        self.summary: TrackSummary | None = None
        self.table: pd.DataFrame | None = None
        self.fraction = 0.0
        self._ui = None

    def _check(self) -> None:
        o = self.options
        if o["preset"] not in track_preset_names():
            raise InputError(f"TrackingPanel: preset {o['preset']!r}: use one of {', '.join(track_preset_names())}")
        if o["mode"] is not None and o["mode"] not in MODES:
            raise InputError(f"TrackingPanel: mode {o['mode']!r}: use one of {', '.join(MODES)}")

    # ---- options as JSON ------------------------------------------------------------------------------
    def save(self, path) -> Path:
        return write_text_atomic(path, json.dumps(self.options, indent=1) + "\n")

    def load(self, path) -> TrackingPanel:
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{p}: cannot read the tracking options ({e})") from None
        if not isinstance(data, dict) or set(data) - set(FIELDS):
            raise InputError(f"{p}: expected an object with the fields {', '.join(FIELDS)}")
        self.options.update(data)
        self._check()
        return self

    # ---- the button -----------------------------------------------------------------------------------
    def _progress(self, fraction: float) -> None:
        self.fraction = float(fraction)
        if self._ui is not None:
            self._ui["bar"].value = int(round(100 * self.fraction))

    def run(self, resume: bool = False) -> TrackSummary:
        """Track with the current options (the Run button); the table is read back into :attr:`table`."""
        o = self.options
        self.summary = track_session(
            self.session,
            out=self.out,
            template=o["template"],
            frames=o["frames"],
            params=o["preset"],
            cloud=o["cloud"],
            measure_every=o["measure_every"],
            mode=o["mode"],
            step=o["step"],
            resume=resume,
            callback=self._progress,
        )
        self.table = T.read_table(self.out, require_xyz=False)
        if self._ui is not None:
            self._ui["out"].clear_output()
            with self._ui["out"]:
                from IPython.display import display

                display(self.results())
        return self.summary

    def results(self) -> pd.DataFrame:
        """The table 7.3 columns of the last run (frames, trajectories, per frame, mean length) and its refills."""
        if self.summary is None:
            raise InputError("TrackingPanel: run the tracking first")
        s = self.summary
        return pd.DataFrame(
            [
                {
                    "sequence": self.session.path.name,
                    "frames": s.frames,
                    "trajectories": s.trajectories,
                    "per_frame": round(s.per_frame, 1),
                    "length_frames": round(s.mean_length, 2),
                    "refilled": s.refilled,
                    "point_frames_per_s": round(s.point_frames / max(s.timings_s.get("track", np.nan), 1e-9)),
                }
            ]
        )

    def ends(self) -> pd.Series:
        """How the trajectories ended (status name → count)."""
        if self.summary is None:
            raise InputError("TrackingPanel: run the tracking first")
        return pd.Series(self.summary.ends, name="trajectories").sort_values(ascending=False)

    # ---- views ----------------------------------------------------------------------------------------
    def figure(self):
        """Tracked points per frame (new ones from the refill shaded) — the static picture."""
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3))
        if self.table is not None:
            t = T.tracked_rows(self.table)
            origin = t["origin"] if "origin" in t.columns else pd.Series(0, index=t.index)
            counts = t.groupby([t["frame"], origin]).size().unstack(fill_value=0)
            bottom = np.zeros(len(counts))
            for col, label in ((0, "first cloud"), (1, "density refill")):
                if col in counts.columns:
                    ax.bar(counts.index, counts[col], bottom=bottom, label=label)
                    bottom += counts[col].to_numpy()
            ax.legend(loc="lower right")
        ax.set_xlabel("frame")
        ax.set_ylabel("tracked points")
        ax.set_title("surface tracking")
        fig.tight_layout()
        return fig

    def widget(self):
        import ipywidgets as W

        o = self.options
        frames = self.session.frames
        lo, hi = (frames[0], frames[-1]) if o["frames"] is None else map(int, str(o["frames"]).split(":"))
        ui = {
            "preset": W.Dropdown(options=list(track_preset_names()), value=o["preset"], description="preset"),
            "mode": W.ToggleButtons(options=["(preset)", *MODES], value=o["mode"] or "(preset)", description="mode"),
            "measure_every": W.IntText(value=o["measure_every"] or 0, description="measure every"),
            "step": W.IntText(value=o["step"] or 0, description="pixel shift"),
            "frames": W.IntRangeSlider(value=(lo, hi), min=frames[0], max=frames[-1], description="frames"),
            "run": W.Button(description="Track", button_style="primary"),
            "bar": W.IntProgress(value=0, min=0, max=100, description="progress"),
            "out": W.Output(),
        }

        def sync(_=None):
            o["preset"] = ui["preset"].value
            o["mode"] = None if ui["mode"].value == "(preset)" else ui["mode"].value
            o["measure_every"] = ui["measure_every"].value or None
            o["step"] = ui["step"].value or None
            a, b = ui["frames"].value
            o["frames"] = f"{a}:{b}"

        def click(_):
            sync()
            try:
                self.run()
            except InputError as e:
                with ui["out"]:
                    print(f"error: {e}")

        for k in ("preset", "mode", "measure_every", "step", "frames"):
            ui[k].observe(sync, names="value")
        ui["run"].on_click(click)
        self._ui = ui
        return W.VBox([ui[k] for k in ("preset", "mode", "measure_every", "step", "frames", "run", "bar", "out")])


__all__ = ["TrackingPanel", "FIELDS"]
