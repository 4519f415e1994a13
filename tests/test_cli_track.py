"""`dapuzzo track` end to end on the synthetic head sequence: the JSON summary on stdout and nothing else there,
the table it describes, a CSV output, bad input in one line with exit status 2 and nothing written."""

import json

import pandas as pd

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.tracking import table as T


def test_track_json_to_stdout_describes_the_written_table(head_sequence, tmp_path, capsys):
    s, cloud = head_sequence
    out = tmp_path / "traj.parquet"
    rc = main(
        [
            "track",
            str(s),
            "--out",
            str(out),
            "--cloud",
            str(cloud),
            "--frames",
            "0:3",
            "--frame-rate",
            "25",
            "--json",
            "-",
            "--quiet",
        ]
    )
    cap = capsys.readouterr()
    assert rc == 0
    d = json.loads(cap.out)  # stdout is the JSON and nothing else
    assert "trajectories over 4 frames" in cap.err and str(out) in cap.err
    t = pd.read_parquet(out)
    tracked = T.tracked_rows(t)
    assert d["frames"] == 4 and d["trajectories"] == t.point_id.nunique() and d["point_frames"] == len(tracked)
    assert sorted(tracked.frame.unique()) == [0, 1, 2, 3] and tracked.groupby("frame").size().min() > 1000
    assert {"VX", "AX", "time_s"} <= set(t.columns) and T.read_metadata(out)["frame_rate_hz"] == 25.0
    assert not list(tmp_path.glob("*.partial")) and not list(tmp_path.glob("*.state.npz"))


def test_track_csv_out_and_json_file(head_sequence, tmp_path, capsys):
    s, cloud = head_sequence
    rc = main(
        [
            "track",
            str(s),
            "--out",
            str(tmp_path / "t.csv"),
            "--cloud",
            str(cloud),
            "--frames",
            "1:2",
            "--mode",
            "frame-to-frame",
            "--second-order-strain",
            "off",
            "--json",
            str(tmp_path / "t.json"),
            "--quiet",
        ]
    )
    assert rc == 0 and "written to" in capsys.readouterr().out
    d = json.loads((tmp_path / "t.json").read_text())
    t = pd.read_csv(tmp_path / "t.csv")
    assert d["frames"] == 2 and set(t.frame) == {1, 2} and d["point_frames"] == int((t.status == 0).sum())


def test_track_bad_input_is_one_line_and_writes_nothing(head_sequence, tmp_path, capsys):
    s, cloud = head_sequence
    cases = [
        (["track", str(tmp_path / "nowhere"), "--out", str(tmp_path / "a.parquet")], "nowhere"),
        (["track", str(s), "--out", str(tmp_path / "a.parquet"), "--preset", "running"], "running"),
        (["track", str(s), "--out", str(tmp_path / "a.parquet"), "--frames", "3:3"], "at least two"),
        (["track", str(s), "--out", str(tmp_path / "a.txt")], ".parquet or .csv"),
        (["track", str(s), "--out", str(cloud), "--cloud", str(cloud)], "never overwritten"),
        (["track", str(s), "--out", str(tmp_path / "a.parquet"), "--template", "top"], "'top'"),
        (["track", str(s), "--out", str(tmp_path / "a.parquet"), "--second-order-strain", "much"], "or off"),
        (["track", str(s), "--out", str(tmp_path / "a.parquet"), "--second-order-strain", "-0.1"], "second_order"),
    ]
    before = cloud.read_bytes()
    for argv, needle in cases:
        rc = main(argv)
        err = capsys.readouterr().err.strip()
        assert rc == 2, (argv, err)
        assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert cloud.read_bytes() == before and not list(tmp_path.iterdir())


def test_wallis_prefilter_from_the_cli_into_the_outputs(head_sequence, tmp_path, capsys):
    """--wallis on measure and track: the parameters in the JSON summary and the table's metadata; the baseball
    preset turns it on, as the thesis did; bad parameters are one line."""
    from dapuzzo_nb.imaging.wallis import WallisParams
    from dapuzzo_nb.pipeline.track import track_session

    s, cloud = head_sequence
    rc = main(
        [
            "measure",
            str(s),
            "--step",
            "4",
            "--wallis",
            "window=31",
            "--out",
            str(tmp_path / "w.ply"),
            "--json",
            "-",
            "--quiet",
        ]
    )
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["wallis"]["window"] == 31 and d["matched_points"] > 500
    rc = main(
        [
            "track",
            str(s),
            "--cloud",
            str(cloud),
            "--frames",
            "0:2",
            "--wallis",
            "on",
            "--out",
            str(tmp_path / "w.parquet"),
            "--quiet",
        ]
    )
    assert rc == 0 and T.read_metadata(tmp_path / "w.parquet")["wallis"] == WallisParams().to_dict()
    t = T.tracked_rows(pd.read_parquet(tmp_path / "w.parquet"))
    assert t.groupby("frame").size().min() > 0.8 * (t.frame == 0).sum()
    capsys.readouterr()
    summary = track_session(s, out=tmp_path / "b.parquet", cloud=cloud, frames="0:1", params="baseball")
    assert T.read_metadata(tmp_path / "b.parquet")["wallis"] == WallisParams().to_dict() and summary.frames == 2
    for argv in (
        ["measure", str(s), "--wallis", "window=4"],
        ["track", str(s), "--out", str(tmp_path / "x.parquet"), "--wallis", "strength=2"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "--wallis" in err and len(err.splitlines()) == 1, err


def _with_frame_rate(src, dst, value):
    import shutil

    shutil.copytree(src, dst)
    cal = dst / "calibration.toml"
    text = cal.read_text()
    assert "[metadata]" in text and "frame_rate_hz" not in text
    cal.write_text(text.replace("[metadata]\n", f"[metadata]\nframe_rate_hz = {value}\n", 1))
    return dst


def test_track_takes_the_sessions_frame_rate_and_refuses_a_bad_one(head_sequence, tmp_path, capsys):
    s, cloud = head_sequence
    s30 = _with_frame_rate(s, tmp_path / "s30", "30.0")
    out = tmp_path / "traj.parquet"
    rc = main(["track", str(s30), "--out", str(out), "--cloud", str(cloud), "--frames", "0:2", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    t = pd.read_parquet(out)
    assert T.read_metadata(out)["frame_rate_hz"] == 30.0 and (t.time_s == t.frame / 30.0).all()
    out2 = tmp_path / "traj25.parquet"  # --frame-rate wins
    rc = main(["track", str(s30), "--out", str(out2), "--cloud", str(cloud), "--frames", "0:1", "--frame-rate", "25",
               "--quiet"])  # fmt: skip
    assert rc == 0 and T.read_metadata(out2)["frame_rate_hz"] == 25.0
    bad = _with_frame_rate(s, tmp_path / "bad", '"fast"')
    capsys.readouterr()
    rc = main(["track", str(bad), "--out", str(tmp_path / "x.parquet"), "--cloud", str(cloud), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "frame_rate_hz" in err and "calibration.toml" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.parquet").exists()
