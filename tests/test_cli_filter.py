"""`dapuzzo filter` end to end: derived thresholds printed and in the JSON, the same columns out, removed
point-frames dropped with known labels, bad input in one line and nothing written."""

import json

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.synth.false_tracks import inject_errors, removal_scores
from dapuzzo_nb.synth.trajectories import head_trajectories
from dapuzzo_nb.tracking import table as T


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("filter")
    inj = inject_errors(head_trajectories(15, 700, seed=3), fraction=0.1, seed=4)
    T.write_table(d / "traj.parquet", inj.table, {"units": "mm", "frame_rate_hz": 25.0, "cameras": []})
    plain = inj.table[inj.tracked][["point_id", "frame", "X", "Y", "Z"]].assign(extra=7)
    plain.to_csv(d / "traj.csv", index=False)
    return d, inj


def test_derived_thresholds_json_and_output(files, capsys):
    d, inj = files
    rc = main(
        [
            "filter",
            str(d / "traj.parquet"),
            "--out",
            str(d / "f.parquet"),
            "--json",
            str(d / "r.json"),
            "--cuts",
            str(d / "cuts.csv"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert "max_velocity" in out and "voxel_size" in out and "(data: mean" in out and "wrote" in out
    rep = json.loads((d / "r.json").read_text())
    assert set(rep["thresholds"]) == {"min_frames", "velocity", "uniformity"}
    assert rep["thresholds"]["uniformity"]["method"] == "neighbours"
    assert rep["derived"]["velocity"]["max_velocity"]["suggested"] == rep["thresholds"]["velocity"]["max_velocity"]
    f = pd.read_parquet(d / "f.parquet")
    assert list(f.columns) == list(inj.table.columns)
    assert T.read_metadata(d / "f.parquet")["frame_rate_hz"] == 25.0
    assert "filter" in T.read_metadata(d / "f.parquet")
    # what was dropped, scored against the labels
    kept = f[f.status == 0].set_index(["point_id", "frame"]).index
    idx = inj.table.set_index(["point_id", "frame"]).index
    removed = inj.tracked & ~idx.isin(kept)
    sc = removal_scores(removed, inj)
    assert sc.attrs["recall"] > 0.9 and sc.loc["correct: in clean trajectories", "fraction_removed"] < 0.02
    assert rep["summary"]["rows_removed"] == int(removed.sum())
    assert rep["summary"]["rows_tracked"] == int(inj.tracked.sum())
    assert rep["summary"]["rows_kept"] == int(inj.tracked.sum() - removed.sum())
    cuts = pd.read_csv(d / "cuts.csv")
    assert {"point_id", "frame", "reason", "value", "threshold"} <= set(cuts.columns) and len(cuts) > 0


def test_csv_with_given_thresholds_and_json_to_stdout(files, capsys):
    d, _ = files
    rc = main(
        [
            "filter",
            str(d / "traj.csv"),
            "--out",
            str(d / "f.csv"),
            "--max-velocity",
            "5",
            "--max-acceleration",
            "4",
            "--uniformity",
            "15,8,,20,15",
            "--uniformity-method",
            "grid",
            "--json",
            "-",
        ]
    )
    cap = capsys.readouterr()
    assert rc == 0
    rep = json.loads(cap.out)  # stdout holds the JSON only
    u = rep["thresholds"]["uniformity"]
    assert (u["voxel_size"], u["min_density"], u["max_difference_pct"], u["max_angle_deg"]) == (15.0, 8, 20.0, 15.0)
    assert u["min_velocity"] > 0 and rep["thresholds"]["velocity"]["max_velocity"] == 5.0
    assert "thresholds" in cap.err
    f = pd.read_csv(d / "f.csv")
    assert list(f.columns) == ["point_id", "frame", "X", "Y", "Z", "extra"] and (f["extra"] == 7).all()
    assert 0 < len(f) < len(pd.read_csv(d / "traj.csv"))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--max-velocity", "0"], "max_velocity must be > 0"),
        (["--uniformity", "1e6,10,,,"], "not smaller than the scene"),
        (["--uniformity", "1,2,3"], "needs 5 comma-separated values"),
        (["--no-velocity-filter", "--no-uniformity-filter"], "nothing to do"),
        (["--drift-window", "-3"], "drift_window must be > 0"),
        (["--uniformity-method", "grid", "--support", "3"], "belong to --uniformity-method neighbours"),
    ],
)
def test_bad_options_one_line_nothing_written(files, capsys, extra, message):
    d, _ = files
    out = d / "bad_out.parquet"
    rc = main(["filter", str(d / "traj.parquet"), "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_bad_tables(files, tmp_path, capsys):
    d, _ = files
    t = pd.read_csv(d / "traj.csv")
    cases = {
        "empty.csv": t.iloc[:0],
        "nan.csv": t.assign(X=np.where(t.index == 5, np.nan, t.X)),
        "nocol.csv": t.drop(columns=["Z"]),
    }
    for name, df in cases.items():
        df.to_csv(tmp_path / name, index=False)
    for name, msg in (("empty.csv", "empty"), ("nan.csv", "NaN or infinite"), ("nocol.csv", "missing column")):
        rc = main(["filter", str(tmp_path / name), "--out", str(tmp_path / "o.csv")])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and name in err
    assert not (tmp_path / "o.csv").exists()
    rc = main(["filter", str(d / "traj.csv"), "--out", str(d / "traj.csv")])
    assert rc == 2 and "overwrite the input" in capsys.readouterr().err


def test_neighbours_window_and_support_from_the_cli(files, capsys):
    d, _ = files
    for window, support in ((8, 2), (0, 0)):
        out = d / f"w{window}.parquet"
        argv = ["filter", str(d / "traj.parquet"), "--out", str(out), "--json", "-"]
        rc = main([*argv, "--drift-window", str(window), "--support", str(support)])
        rep = json.loads(capsys.readouterr().out)
        assert rc == 0 and out.exists()
        u = rep["thresholds"]["uniformity"]
        assert (u["drift_window"], u["support"], u["method"]) == (window, support, "neighbours")


def test_velocity_model_from_the_cli(files, capsys):
    d, _ = files
    out = d / "lin.parquet"
    rc = main(["filter", str(d / "traj.parquet"), "--out", str(out), "--json", "-", "--velocity-model", "linear"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and out.exists() and rep["thresholds"]["uniformity"]["velocity_model"] == "linear"
    bad = d / "bad.parquet"
    argv = ["filter", str(d / "traj.parquet"), "--out", str(bad), "--uniformity-method", "grid"]
    rc = main([*argv, "--velocity-model", "linear"])
    assert rc == 2 and "belong to --uniformity-method neighbours" in capsys.readouterr().err and not bad.exists()
