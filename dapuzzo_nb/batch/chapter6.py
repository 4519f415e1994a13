"""Thesis chapter 6 end to end: measure a session at several pixel shifts, compare with the CMM.

:func:`run_chapter6` is what ``make demo``, ``notebooks/06_validation.ipynb`` and
``notebooks/04_surface_measurement.ipynb`` call: dense matching + forward intersection at the
pixel shifts of section 6.2 (table 6.1), alignment and distances of the CMM profiles to the 1-pixel
cloud (tables 6.2 / 6.3, section 6.3), clouds at coarser shifts against the 1-pixel cloud (table 6.4)
and the consistency check of section 6.5. On a synthetic session it also measures the clouds against
the analytic ground-truth surface (``truth`` table: accuracy and the honesty of the reported σ).
Every cloud is written as it is finished (``out_dir/cloud_<shift>px.ply``); a run that is started
again reuses the clouds already written (``resume=True``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.compare import compare_cloud_to_reference, consistency_table, surface_to_surface
from dapuzzo_nb.compare.stats import table_6_1, table_6_2, table_6_3, table_6_4, with_thesis
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import write_text_atomic
from dapuzzo_nb.pipeline import measure_session
from dapuzzo_nb.surface import read_point_cloud, write_point_cloud
from dapuzzo_nb.surface.stats import shift_label
from dapuzzo_nb.synth.head import DummyHead
from dapuzzo_nb.synth.session import read_cmm_reference
from dapuzzo_nb.synth.validation import truth_accuracy

THESIS_SHIFTS = (1, 2, 3, 4, 6, 8)


@dataclass(frozen=True)
class Chapter6Result:
    """Clouds by label, the tables ("6.1", "6.2", "6.3", "6.4", "consistency", optional "truth"),
    the CMM comparison of the 1-pixel (finest) cloud, and seconds per stage."""

    session_dir: Path
    clouds: dict
    tables: dict
    comparison: object
    timings_s: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)


def _load_head(session_dir: Path):
    p = session_dir / "truth" / "head.json"
    if not p.exists():
        return None
    return DummyHead.from_json(p.read_text())


def run_chapter6(
    session_dir,
    out_dir=None,
    *,
    steps=THESIS_SHIFTS,
    preset: str = "dummy",
    template: str | None = None,
    method: str = "3nn",
    frame: int | None = None,
    resume: bool = True,
    reference=None,
    log=print,
) -> Chapter6Result:
    """Measure ``session_dir`` at each pixel shift of ``steps`` and reproduce tables 6.1–6.4.

    reference: CMM points (n, 3) [mm] in their own frame; default ``reference/cmm_profiles.csv``.
    out_dir: where the clouds, ``tables.json`` and the report go (None: nothing written).
    """
    steps = sorted({int(s) for s in steps})
    if not steps or steps[0] < 1:
        raise InputError(f"steps: pixel shifts must be positive integers, got {steps}")
    session_dir = Path(session_dir)
    session = Session.open(session_dir)
    if not session.calibrated:
        raise InputError(f"{session_dir}: chapter 6 needs a calibrated session (calibration.toml)")
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    timings: dict = {}
    files: dict = {}
    clouds: dict = {}
    for step in steps:
        label = shift_label(step)
        path = out / f"cloud_{step}px.ply" if out is not None else None
        t0 = time.perf_counter()
        if resume and path is not None and path.exists():
            cloud = read_point_cloud(path)
            log(f"{label}: {len(cloud)} points (reused {path})")
        else:
            # the thesis's blunder rule (σ > 1.5 mm, table 6.1) for the dummy-head tables
            m = measure_session(session, frame=frame, template=template, params=preset, step=step, blunders="thesis")
            cloud = m.cloud
            if cloud is None or len(cloud) == 0:
                raise InputError(f"{session_dir}: no 3-D points at a pixel shift of {step}")
            if path is not None:
                write_point_cloud(path, cloud)
            log(f"{label}: {len(cloud)} points in {time.perf_counter() - t0:.1f} s")
        if path is not None:
            files[label] = path
        timings[f"measure {label}"] = time.perf_counter() - t0
        clouds[label] = cloud

    tables: dict = {"6.1": table_6_1({lab: c.sigma for lab, c in clouds.items()})}
    finest = clouds[shift_label(steps[0])]
    if reference is None:
        reference, _ = read_cmm_reference(session_dir)
    t0 = time.perf_counter()
    comparison = compare_cloud_to_reference(finest.xyz, reference, method=method)
    comparison.raise_problems(f"{session_dir}: CMM comparison of the {shift_label(steps[0])} cloud")
    timings["compare"] = time.perf_counter() - t0
    tables["6.2"] = table_6_2(comparison.distances_mm[comparison.valid])
    tables["6.3"] = table_6_3(comparison.distances_mm[comparison.valid])
    coarse = {lab: c for lab, c in clouds.items() if lab != shift_label(steps[0])}
    if coarse:
        t0 = time.perf_counter()
        rows = {lab: surface_to_surface(c.xyz, finest.xyz, method=method) for lab, c in coarse.items()}
        tables["6.4"] = table_6_4(rows)
        timings["surface to surface"] = time.perf_counter() - t0
    tables["consistency"] = consistency_table(
        comparison.alignment_mean_abs_mm, float(np.mean(finest.sigma)), comparison.abs_mean_mm
    )
    head = _load_head(session_dir)
    if head is not None and (frame in (None, 0)):
        tables["truth"] = pd.DataFrame({lab: truth_accuracy(c, head) for lab, c in clouds.items()}).T
    if out is not None:
        payload = {name: json.loads(df.to_json(orient="split")) for name, df in tables.items()}
        payload["comparison"] = comparison.to_dict()
        payload["timings_s"] = timings
        write_text_atomic(out / "tables.json", json.dumps(payload, indent=1, default=float))
        files["tables"] = out / "tables.json"
    return Chapter6Result(session_dir, clouds, tables, comparison, timings, files)


def thesis_beside(name: str, ours: pd.DataFrame) -> pd.DataFrame:
    """Our table beside the thesis's (``dapuzzo_nb.compare.stats.with_thesis``)."""
    return with_thesis(name, ours)


def cmm_truth_transform(session_dir) -> np.ndarray | None:
    """The true 4×4 transform CMM reference frame → object (cloud) frame of a synthetic session, else None."""
    p = Path(session_dir) / "truth" / "cmm_transform.json"
    if not p.exists():
        return None
    T = np.asarray(json.loads(p.read_text())["reference_from_object"], dtype=float)
    return np.linalg.inv(T)
