"""TRC (OpenSim), C3D and Parquet export of key-point trajectories: round trips with missing markers."""

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking.export import (
    MarkerData,
    marker_data,
    read_c3d,
    read_keypoints_parquet,
    read_trc,
    write_c3d,
    write_keypoints,
    write_trc,
)
from dapuzzo_nb.tracking.keypoints import KeyPoint, KeyPointSet


def _keypoints(frames=range(3, 13)):
    rng = np.random.default_rng(0)
    rows = []
    for i, name in enumerate(("hand", "elbow", "shoulder")):
        for f in frames:
            lost = name == "elbow" and f in (6, 7)
            p = np.full(3, np.nan) if lost else rng.uniform(-500, 500, 3)
            rows.append((name, i, f, *p, S.KEYPOINT_EMPTY if lost else S.OK))
    return pd.DataFrame(rows, columns=["keypoint", "point_id", "frame", "X", "Y", "Z", "status"])


def test_trc_and_c3d_round_trip_with_missing_markers(tmp_path):
    kp = _keypoints()
    data = marker_data(kp, 60.0)
    assert data.xyz.shape == (10, 3, 3) and np.isnan(data.xyz[3:5, 1]).all()
    for y_up in (False, True):
        write_trc(tmp_path / "k.trc", data, y_up=y_up)
        back = read_trc(tmp_path / "k.trc", y_up=y_up)
        assert back.names == data.names and back.frame_rate_hz == 60.0 and back.units == "mm"
        assert np.array_equal(back.frames, data.frames)
        assert np.array_equal(np.isnan(back.xyz), np.isnan(data.xyz))
        assert np.nanmax(np.abs(back.xyz - data.xyz)) < 1e-4
    text = (tmp_path / "k.trc").read_text().splitlines()
    assert text[0].startswith("PathFileType\t4\t(X/Y/Z)") and text[2].split("\t")[:4] == ["60", "60", "10", "3"]
    assert text[3].split("\t")[:3] == ["Frame#", "Time", "hand"] and text[6].split("\t")[0] == "4"  # frame 3 + 1
    raw = read_trc(tmp_path / "k.trc")  # Y-up file read without conversion: (X, Z, -Y)
    assert np.allclose(raw.xyz[0, 0], [data.xyz[0, 0, 0], data.xyz[0, 0, 2], -data.xyz[0, 0, 1]], atol=1e-4)
    write_c3d(tmp_path / "k.c3d", data)
    c = read_c3d(tmp_path / "k.c3d")
    assert c.names == data.names and c.frame_rate_hz == 60.0 and c.units == "mm"
    assert np.array_equal(c.frames, data.frames)
    assert np.array_equal(np.isnan(c.xyz), np.isnan(data.xyz))
    assert np.nanmax(np.abs(c.xyz - data.xyz)) < 1e-3  # float32 storage


def test_parquet_and_dispatch_by_suffix(tmp_path):
    kp = _keypoints()
    ks = KeyPointSet(
        "arm", tuple(KeyPoint(n) for n in ("shoulder", "elbow", "hand")), connections=(("shoulder", "elbow"),)
    )
    write_keypoints(tmp_path / "k.parquet", kp, frame_rate_hz=60.0, keypoint_set=ks)
    df, meta = read_keypoints_parquet(tmp_path / "k.parquet")
    pd.testing.assert_frame_equal(df, kp)
    assert (
        meta["keypoint_set"] == "arm" and meta["connections"] == [["shoulder", "elbow"]] and meta["frame_rate_hz"] == 60
    )
    write_keypoints(tmp_path / "k.trc", kp, frame_rate_hz=60.0, keypoint_set=ks)
    assert read_trc(tmp_path / "k.trc").names == ["shoulder", "elbow", "hand"]  # the set's order
    with pytest.raises(InputError, match="frame rate is needed"):
        write_keypoints(tmp_path / "x.c3d", kp)
    with pytest.raises(InputError, match="unknown key-point format"):
        write_keypoints(tmp_path / "x.bvh", kp, frame_rate_hz=60)
    with pytest.raises(InputError, match="does not exist"):
        write_keypoints(tmp_path / "nope" / "x.trc", kp, frame_rate_hz=60)
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(InputError, match="not a TRC file"):
        (tmp_path / "bad.trc").write_text("hello\n" * 6)
        read_trc(tmp_path / "bad.trc")
    with pytest.raises(InputError, match="marker names must be unique"):
        MarkerData([0], ["a", "a"], np.zeros((1, 2, 3)), 10)
