"""`dapuzzo keypoints`: a JSON set tracked through a table and written as TRC, C3D and Parquet; errors."""

import json

import numpy as np
import pytest

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.synth.keypoint_truth import joint_keypoints
from dapuzzo_nb.synth.trajectories import arm_trajectories
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.export import read_c3d, read_keypoints_parquet, read_trc
from dapuzzo_nb.tracking.keypoints import KeyPoint, KeyPointSet, keypoint_accuracy


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("kp")
    st = arm_trajectories(20, 800, seed=5)
    T.write_table(d / "arm.parquet", st.table, {"units": "mm", "frame_rate_hz": 50.0})
    st.table.to_csv(d / "arm.csv", index=False)
    ks, truth = joint_keypoints(st, 10, 120.0)
    ks.save(d / "joints.json")
    KeyPointSet("bad", (KeyPoint("far", frame=3, position=(9e4, 0, 0), size=10.0),)).save(d / "far.json")
    return d, truth


def test_trc_c3d_parquet(files, capsys):
    d, truth = files
    for suffix in (".trc", ".c3d", ".parquet"):
        rc = main(
            ["keypoints", str(d / "arm.parquet"), "--keypoints", str(d / "joints.json"), "--out", str(d / f"j{suffix}")]
        )
        assert rc == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "elbow" in out and "20/20 frames" in out
    trc, c3d = read_trc(d / "j.trc"), read_c3d(d / "j.c3d")
    assert trc.names == ["shoulder", "elbow", "wrist"] == c3d.names and trc.frame_rate_hz == 50.0 == c3d.frame_rate_hz
    assert np.nanmax(np.abs(trc.xyz - c3d.xyz)) < 1e-2
    kp, meta = read_keypoints_parquet(d / "j.parquet")
    assert meta["connections"] == [["shoulder", "elbow"], ["elbow", "wrist"]] and "VX_mm_s" in kp.columns
    _, acc = keypoint_accuracy(kp, truth)
    assert acc["mean"].max() < 30.0  # large cubes approximate the joints (tests/test_tracking_keypoints.py)


def test_json_stdout_frame_rate_and_errors(files, capsys):
    d, _ = files
    rc = main(
        [
            "keypoints",
            str(d / "arm.csv"),
            "--keypoints",
            str(d / "joints.json"),
            "--out",
            str(d / "c.trc"),
            "--frame-rate",
            "100",
            "--json",
            "-",
            "--y-up",
        ]
    )
    cap = capsys.readouterr()
    assert rc == 0
    rep = json.loads(cap.out)
    assert rep["frame_rate_hz"] == 100.0 and [r["frames_tracked"] for r in rep["per_keypoint"]] == [20, 20, 20]
    assert read_trc(d / "c.trc").frame_rate_hz == 100.0
    for args, msg in (
        ([str(d / "arm.csv"), "--keypoints", str(d / "joints.json"), "--out", str(d / "x.trc")], "no frame rate"),
        (
            [str(d / "arm.parquet"), "--keypoints", str(d / "far.json"), "--out", str(d / "x.trc")],
            "outside every trajectory",
        ),
        ([str(d / "arm.parquet"), "--keypoints", str(d / "none.json"), "--out", str(d / "x.trc")], "not found"),
        (
            [str(d / "arm.parquet"), "--keypoints", str(d / "joints.json"), "--out", str(d / "x.bvh")],
            "unknown key-point format",
        ),
    ):
        rc = main(["keypoints", *args])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err
    assert not (d / "x.trc").exists()
