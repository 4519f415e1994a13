"""Surface tracking of a synthetic head sequence against its exact motion truth (thesis ch. 7; docs/tracking.md).

The sequence (tests/conftest.py): the nodding, mouth-opening dummy head, validation triplet at 0.4 scale, skin
texture glued to the material points, noise 2 grey. Truth: the material point every trajectory started on, where
it is in every frame (synth.tracking_truth).
"""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.acquisition.session import write_image
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.pipeline.track import parse_frames, track_session
from dapuzzo_nb.status import Status
from dapuzzo_nb.surface import read_point_cloud, write_point_cloud
from dapuzzo_nb.synth.tracking_truth import error_summary, tracking_errors
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.kinematics import add_kinematics
from dapuzzo_nb.tracking.storage import read_text, write_text


@pytest.fixture(scope="module")
def tracked(head_sequence, tmp_path_factory):
    s, cloud = head_sequence
    out = {}
    for mode in ("reference", "frame-to-frame"):
        p = tmp_path_factory.mktemp("track") / f"{mode}.parquet"
        summary = track_session(s, out=p, cloud=cloud, mode=mode, frame_rate_hz=25.0)
        out[mode] = (p, summary, pd.read_parquet(p))
    return out


def test_tracked_points_follow_their_material_points(head_sequence, tracked):
    s, cloud = head_sequence
    n0 = len(read_point_cloud(cloud))
    for mode, (_, summary, table) in tracked.items():
        table = T.validate_table(table)  # the schema's rules: no duplicate rows, ends carry a status
        err = error_summary(tracking_errors(table, s, "centre"))
        # at 0.4 scale (≈ 1.25 mm/px) the measurement alone has median errors of about 0.1 mm
        assert err["median_mm"] < 0.25 and err["p95_mm"] < 1.0 and err["blunders_pct"] < 3.0, (mode, err)
        assert summary.frames == 5 and summary.mean_length >= 3.0, (mode, summary)
        last = table[(table.frame == 4) & (table.status == 0)]
        assert len(last) >= 0.85 * n0, (mode, len(last), n0)
        # every end carries a reason, the trajectories reaching the last frame are counted as such
        ended = table[table.status != 0]
        assert ended[list(T.XYZ)].isna().all().all() and set(ended.status) <= set(int(v) for v in Status)
        assert summary.ends.get("track_end_of_sequence", 0) == len(last)
        # velocity and acceleration from the streamed conversion equal the whole-table computation
        again = add_kinematics(table.drop(columns=[c for c in table if c.startswith(("V", "A", "sigma_V", "sigma_A"))]))
        for c in ("VX", "AZ", "sigma_VY"):
            assert np.allclose(table[c], again[c], equal_nan=True, atol=1e-9), c
        assert np.allclose(table.time_s, table.frame / 25.0)
    ref = error_summary(tracking_errors(tracked["reference"][2], s, "centre"))
    f2f = error_summary(tracking_errors(tracked["frame-to-frame"][2], s, "centre"))
    assert ref["median_last_frame_mm"] <= 1.05 * f2f["median_last_frame_mm"], (ref, f2f)


def test_resume_continues_an_interrupted_run(head_sequence, tracked, tmp_path):
    s, cloud = head_sequence
    out = tmp_path / "t.parquet"

    def stop(fraction):
        if fraction >= 0.5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        track_session(s, out=out, cloud=cloud, callback=stop)
    assert not out.exists() and (tmp_path / "t.parquet.partial").exists()
    with pytest.raises(InputError, match="another run"):
        track_session(s, out=out, cloud=cloud, mode="frame-to-frame", resume=True)
    summary = track_session(s, out=out, cloud=cloud, resume=True, frame_rate_hz=25.0)
    assert "resumed after frame 2" in summary.messages
    a = tracked["reference"][2]
    b = pd.read_parquet(out)
    assert len(a) == len(b) and np.allclose(a[list(T.XYZ)], b[list(T.XYZ)], equal_nan=True, atol=1e-9)
    assert not (tmp_path / "t.parquet.partial").exists() and not (tmp_path / "t.parquet.state.npz").exists()


def test_two_d_mode_in_one_camera(head_sequence, tmp_path):
    s, cloud = head_sequence
    one = tmp_path / "one"
    shutil.copytree(s / "images" / "centre", one / "images" / "centre")
    c = read_point_cloud(cloud)
    out = tmp_path / "2d.csv"
    summary = track_session(one, out=out, cloud=cloud)
    t = T.read_table(out, require_xyz=False)
    assert {"u", "v", "sigma_u", "sigma_v"} <= set(t.columns) and "X" not in t.columns
    tr = t[t.status == 0]
    # every point starts at its cloud position in the template image and moves with the head (about 1 px/frame)
    first = tr[tr.frame == 0].set_index("point_id")
    assert np.allclose(first[["u", "v"]].to_numpy(), c.image_points[first.index, 0])
    step = tr.groupby("point_id")[["u", "v"]].diff().dropna()
    assert 0.2 < np.median(np.hypot(step.u, step.v)) < 3.0 and summary.mean_length >= 3.0


def test_text_formats_round_trip(tracked, tmp_path):
    table = tracked["reference"][2]
    tr = T.tracked_rows(table)
    for layout in ("frame-major", "point-major"):
        p = write_text(tmp_path / f"{layout}.txt", table, layout=layout)
        first = p.read_text().splitlines()[1:4]
        assert first[0].strip().isdigit() and len(first[1].split()) == 7  # point/frame number + u v per camera
        back = read_text(p)
        assert len(back) == len(tr)
        m = back.merge(tr, on=["point_id", "frame"], suffixes=("", "_t"))
        assert np.allclose(m.u_left, m.u_left_t, atol=1e-4, equal_nan=True)


def test_bad_input(head_sequence, tmp_path):
    s, cloud = head_sequence
    with pytest.raises(InputError, match="at least two"):
        track_session(s, out=tmp_path / "a.parquet", cloud=cloud, frames="2:2")
    with pytest.raises(InputError, match="A:B"):
        parse_frames("3", [0, 1, 2])
    with pytest.raises(InputError, match="no frame"):
        parse_frames("7:9", [0, 1, 2])
    # a cloud of another session: its image coordinates are not the projections of its points here
    c = read_point_cloud(cloud)
    moved = type(c)(c.xyz + [40.0, 0.0, 0.0], c.sigma, c.cov, c.colour, c.image_points, c.camera_names, c.diagnostics)
    write_point_cloud(tmp_path / "other.ply", moved)
    with pytest.raises(InputError, match="do not fit"):
        track_session(s, out=tmp_path / "b.parquet", cloud=tmp_path / "other.ply")
    with pytest.raises(InputError, match="nobody"):
        track_session(s, out=tmp_path / "c.parquet", cloud=cloud, template="nobody")
    with pytest.raises(InputError, match="input of the run"):
        track_session(s, out=s / "calibration.toml", cloud=cloud)
    with pytest.raises(InputError, match=".parquet or .csv"):
        track_session(s, out=tmp_path / "d.ply", cloud=cloud)


def test_untextured_frames_end_every_trajectory_with_a_status(head_sequence, tmp_path):
    s, cloud = head_sequence
    flat = tmp_path / "flat"
    shutil.copytree(s, flat)
    for cam in ("left", "centre", "right"):
        for f in (2, 3, 4):
            write_image(flat, cam, f, np.full((192, 256), 90, np.uint8))
    summary = track_session(flat, out=tmp_path / "f.parquet", cloud=cloud)
    t = pd.read_parquet(tmp_path / "f.parquet")
    assert (t[t.frame >= 2].status != 0).all() and "every trajectory ended at frame 2" in summary.messages
    assert set(summary.ends) & {"track_search_failed", "track_temporal_rejected"}


def test_sessions_whose_cameras_disagree_on_frames_are_refused(head_sequence, tmp_path):
    s, cloud = head_sequence
    missing = tmp_path / "missing"
    shutil.copytree(s, missing)
    (missing / "images" / "right" / "000003.png").unlink()
    with pytest.raises(InputError, match="frames missing that other cameras have: 000003"):
        track_session(missing, out=tmp_path / "m.parquet", cloud=cloud)
    shifted = tmp_path / "shifted"
    shutil.copytree(s, shifted)
    d = shifted / "images" / "left"
    for f in sorted(d.glob("*.png"), reverse=True):
        f.rename(d / f"{int(f.stem) + 10:06d}.png")
    with pytest.raises(InputError, match="frames missing"):
        track_session(shifted, out=tmp_path / "s.parquet", cloud=cloud)


def test_a_camera_that_sees_no_tracked_point_is_named(head_sequence, tmp_path):
    s, cloud = head_sequence
    blind = tmp_path / "blind"
    shutil.copytree(s, blind)
    for f in range(1, 5):
        write_image(blind, "right", f, np.full((192, 256), 90, np.uint8))
    summary = track_session(blind, out=tmp_path / "b.parquet", cloud=cloud)
    assert "camera 'right' sees no tracked point from frame 1 on" in summary.messages
    t = pd.read_parquet(tmp_path / "b.parquet")
    later = T.tracked_rows(t)
    later = later[later.frame >= 1]
    # the others go on: every later point-frame is a two-ray intersection of left and centre
    assert len(later) > 0.5 * len(t[t.frame == 0]) and later.u_right.isna().all()
    assert later[["u_left", "u_centre"]].notna().all().all()


def test_sixteen_bit_images_track_as_their_eight_bit_originals(head_sequence, tmp_path):
    """The σ̂0 thresholds follow the images' grey levels: the same frames × 257 in 16 bits track the same points."""
    from dapuzzo_nb.acquisition.session import Session

    s, cloud = head_sequence
    deep = tmp_path / "deep"
    shutil.copytree(s, deep)
    session = Session.open(s)
    for cam in session.camera_names:
        for f in session.frames[:3]:
            write_image(deep, cam, f, session.image(cam, f).astype(np.uint16) * 257)
    summary = track_session(deep, out=tmp_path / "d.parquet", cloud=cloud, frames="0:2")
    assert any("max sigma 0 x 257" in m for m in summary.messages), summary.messages
    t16 = T.tracked_rows(pd.read_parquet(tmp_path / "d.parquet"))
    track_session(s, out=tmp_path / "e.parquet", cloud=cloud, frames="0:2")
    t8 = T.tracked_rows(pd.read_parquet(tmp_path / "e.parquet"))
    assert abs(len(t16) - len(t8)) <= 0.01 * len(t8)
    both = t16.merge(t8, on=["point_id", "frame"], suffixes=("_16", "_8"))
    assert len(both) >= 0.98 * len(t8)
    d = np.linalg.norm(both[["X_16", "Y_16", "Z_16"]].to_numpy() - both[["X_8", "Y_8", "Z_8"]].to_numpy(), axis=1)
    assert np.median(d) < 1e-3
