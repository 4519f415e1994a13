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
    ]
    before = cloud.read_bytes()
    for argv, needle in cases:
        rc = main(argv)
        err = capsys.readouterr().err.strip()
        assert rc == 2, (argv, err)
        assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert cloud.read_bytes() == before and not list(tmp_path.iterdir())
