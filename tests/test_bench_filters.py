"""The code behind the filter figures of docs/trajectory_filters.md (bench/filters.py): the scores it reports are
those of removal_scores over the labelled sets (small run: one set, one seed)."""

import json

import pytest

from dapuzzo_nb.synth.false_tracks import inject_errors, removal_scores
from dapuzzo_nb.tracking.filters import UniformityFilterOptions, filter_trajectories


def test_bench_filters_reports_the_labelled_scores(tmp_path, bench):
    b = bench("filters")
    r = b.score_set("arm_half_scale", 1, UniformityFilterOptions())
    st, inj_seed = b.SETS["arm_half_scale"](0)
    inj = inject_errors(st, fraction=0.1, seed=inj_seed)
    sc = removal_scores(filter_trajectories(inj.table).removed, inj)
    assert r["recall"] == pytest.approx(sc.attrs["recall"]) and r["recall"] > 0.85
    assert r["correct_removed"] == pytest.approx(sc.attrs["false_positive_rate"]) and r["correct_removed"] < 0.03
    assert sum(r["correct_removed_parts"].values()) == pytest.approx(r["correct_removed"])
    parts = r["correct_removed_parts"]
    short = parts["input shorter than min frame"]
    assert r["correct_removed_by_decisions"] == pytest.approx(r["correct_removed"] - short)
    assert set(r["recall_by_kind"]) == {"jump", "slip", "frozen", "erratic"}
    assert r["precision"] == pytest.approx(sc.attrs["precision"])
    out = tmp_path / "f.json"
    assert b.main(["--sets", "arm_half_scale", "--seeds", "1", "--velocity-model", "linear", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["velocity_model"] == "linear" and rep["sets"]["arm_half_scale"]["recall"] >= r["recall"]
    with pytest.raises(SystemExit):
        b.main(["--sets", "nosuchset"])
