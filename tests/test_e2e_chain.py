"""The whole chain as a user runs it, on rendered images with the calibration the toolkit estimated (not the
renderer's cameras): ``dapuzzo calibrate`` on a rendered reference field → the estimated calibration put into a
rendered head sequence of the same rig → ``dapuzzo measure`` (frame 0) → ``dapuzzo track`` → ``dapuzzo compare``
against the session's simulated CMM profiles; the tracked points judged against the exact motion truth.

Full size (640×480): the reference field's circles are too small to calibrate at reduced scales.
"""

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.synth import targets as T
from dapuzzo_nb.synth.render import tracking_skin
from dapuzzo_nb.synth.rigs import rig
from dapuzzo_nb.synth.session import write_dummy_head_session
from dapuzzo_nb.synth.tracking_truth import error_summary, tracking_errors


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    root = tmp_path_factory.mktemp("chain")
    field = T.write_field_session(root / "field", rig("validation-triplet"), noise_sigma=2.0, seed=5, supersample=3)
    assert (
        main(
            [
                "calibrate",
                str(field.folder),
                "--target",
                "field:reference_field.csv",
                "--out",
                str(root / "estimated.toml"),
                "--json",
                str(root / "calibration.json"),
            ]
        )
        == 0
    )
    s = write_dummy_head_session(
        root / "head", scale=1.0, frames=3, projection=False, settings=tracking_skin(1.0), motion="nod", seed=11
    )
    shutil.copy(s / "calibration.toml", root / "renderer.toml")
    shutil.copy(root / "estimated.toml", s / "calibration.toml")  # what a user of the rig would have
    assert (
        main(
            [
                "measure",
                str(s),
                "--step",
                "4",
                "--out",
                str(root / "frame0.ply"),
                "--json",
                str(root / "measure.json"),
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "track",
                str(s),
                "--cloud",
                str(root / "frame0.ply"),
                "--out",
                str(root / "traj.parquet"),
                "--step",
                "4",
                "--json",
                str(root / "track.json"),
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "compare",
                str(root / "frame0.ply"),
                str(s / "reference" / "cmm_profiles.csv"),
                "--json",
                str(root / "compare.json"),
                "--quiet",
            ]
        )
        == 0
    )
    return root, s


def test_estimated_calibration_differs_from_the_renderers(chain):
    from dapuzzo_nb.camera import read_calibration

    root, _ = chain
    est, true = read_calibration(root / "estimated.toml"), read_calibration(root / "renderer.toml")
    pts = np.random.default_rng(0).uniform([-80, -80, -100], [80, 80, 100], (300, 3))
    for e in est:
        t = next(c for c in true if c.name == e.name)
        d = np.abs(e.project(pts) - t.project(pts)).max()
        assert 1e-4 < d < 0.1, (e.name, d)  # estimated (not copied), and good to a tenth of a pixel


def test_measured_cloud_matches_the_cmm_reference(chain):
    root, _ = chain
    m = json.loads((root / "measure.json").read_text())
    c = json.loads((root / "compare.json").read_text())
    # the central camera is the template although the estimated calibration lists the cameras alphabetically
    assert m["template"] == "centre" and m["matched_points"] > 4000
    assert c["alignment_converged"] and c["alignment_mean_abs_mm"] < 0.05 and c["n_used"] > 0.95 * c["n_reference"]
    # thesis table 6.2: 0.20 mm on the real dummy head; at a 4-pixel shift the plane through 3 neighbours of a
    # 2 mm spaced cloud misses a curved surface by up to the facet error
    assert c["abs_mean_mm"] < c["facet_error_mm"] + 0.05, c


def test_tracked_points_follow_their_material_points_with_the_estimated_calibration(chain):
    root, s = chain
    t = pd.read_parquet(root / "traj.parquet")
    errors = tracking_errors(t, s, "centre")
    h = error_summary(errors)
    first = errors[errors.frame == 0].error_mm
    later = errors[errors.frame > 0].error_mm
    assert len(later) > 1.5 * len(first) * 0.9  # both later frames keep ≥ 90 % of the points
    assert later.median() <= 1.5 * first.median() and first.median() < 0.1, h
    assert h["blunders_pct"] < 0.5 and h["drift_ratio"] < 1.5, h
