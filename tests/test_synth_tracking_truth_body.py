"""The tracking truth of the full-body sessions (thesis 7.7): a trajectory table built from the exact truth tracks
is judged error-free, background points stay put, and the tracker on a rendered pitch sequence is judged against
that truth."""

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.pipeline.track import track_session
from dapuzzo_nb.synth import read_tracks, write_body_session
from dapuzzo_nb.synth.tracking_truth import body_tracking_errors, error_summary
from dapuzzo_nb.tracking import table as T


@pytest.fixture(scope="module")
def pitch(tmp_path_factory):
    out = tmp_path_factory.mktemp("body") / "pitch"
    return write_body_session(out, "pitch", scale=0.5, frames=8, seed=5, truth_points=1500)


def test_exact_tracks_are_judged_error_free(pitch):
    tracks = read_tracks(pitch)
    cam = "bottom"
    seen0 = tracks[(tracks.frame == 0) & tracks[f"visible_{cam}"]].point_id
    t = tracks[tracks.point_id.isin(seen0) & tracks.on_surface].copy()
    t["status"] = 0
    table = t[["point_id", "frame", "X", "Y", "Z", f"u_{cam}", f"v_{cam}", "status"]]
    e = body_tracking_errors(table, pitch, cam)
    judged = e[e.judged]
    assert len(judged) > 0.7 * len(e) and judged.on_body.all()  # the others: pixels on the silhouette
    moved = np.linalg.norm(
        judged[["X_true", "Y_true", "Z_true"]].to_numpy() - judged[["X", "Y", "Z"]].to_numpy(), axis=1
    )
    # the truth points move (up to tens of mm over the 8 frames); judged, they are where they should be
    travel = t.groupby("point_id")[["X", "Y", "Z"]].agg(lambda s: s.iloc[-1] - s.iloc[0])
    assert np.median(np.linalg.norm(travel.to_numpy(), axis=1)) > 5.0 and travel.abs().max().max() > 20.0
    assert np.median(moved) < 0.5 and np.percentile(moved, 90) < 2.0  # bilinear truth between pixel centres


def test_tracked_pitch_sequence_against_the_truth(pitch, tmp_path):
    s = track_session(pitch, out=tmp_path / "t.parquet", params="baseball", step=2)
    table = pd.read_parquet(tmp_path / "t.parquet")
    e = body_tracking_errors(table, pitch, T.read_metadata(tmp_path / "t.parquet")["template"])
    body = e[e.on_body & e.judged]
    assert s.frames == 8 and len(body) > 1000
    h = error_summary(body, blunder_mm=10.0)
    assert h["drift_ratio"] < 1.5, h
    # the target: median <= 0.5 px equivalent in object space (depth / focal length of the template)
    cam = Session.open(pitch).camera(T.read_metadata(tmp_path / "t.parquet")["template"])
    mm_per_px = float(np.median(cam.depth(body[list(T.XYZ)].to_numpy()))) / float(np.mean(cam.focal_px))
    assert h["median_mm"] < 0.5 * mm_per_px, (h, mm_per_px)
