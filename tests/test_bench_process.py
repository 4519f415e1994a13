"""bench/process.py's helpers on a tiny session: the figures it reports exist and are sane (not timings)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def P(bench):
    return bench("process")


@pytest.fixture(scope="module")
def tiny(P, tmp_path_factory):
    root = tmp_path_factory.mktemp("process")
    return root, P.head_session(root / "sequences", scale=0.3, seed=2)


def test_run_child_reports_its_own_peak_rss(P, tmp_path):
    ballast = bytearray(300 * 2**20)  # this process is large: a child's figure must not include it
    ballast[:: 2**12] = b"x" * len(ballast[:: 2**12])
    small = P.run_child([sys.executable, "-c", "pass"])
    big = P.run_child([sys.executable, "-c", "b = bytearray(200 * 2**20); b[::4096] = b'x' * len(b[::4096])"])
    assert small["rc"] == 0 and small["wall_s"] > 0
    assert 1 < small["rss_mb"] < 100  # a bare interpreter, not this process's 300 MB nor any other child's
    assert big["rss_mb"] > small["rss_mb"] + 150
    assert len(small["load"]["loadavg"]) == 3
    with pytest.raises(RuntimeError, match="exit 3"):
        P.run_child([sys.executable, "-c", "raise SystemExit(3)"], log=tmp_path / "x.log")
    del ballast


def test_measure_and_compare_rows(P, tiny):
    root, ses = tiny
    work = root / "work"
    m = P.bench_measure(ses, work, step=2, repeats=1, cold=False)
    assert m["points"] > 100 and m["points"] == m["cloud_points_cli"]  # the CLI wrote the cloud the library made
    assert math.isfinite(m["ratio_whole_over_in_process"]) and m["ratio_whole_over_in_process"] > 0
    assert m["peak_rss_mb"] > 50 and m["points_per_s_whole"] > 0 and m["points_per_s_in_process"] > 0
    assert "whole_cold_s" not in m and len(m["whole_warm_runs_s"]) == 1
    assert all(len(x["loadavg"]) == 3 for x in m["loads"])
    t = P.judge(m, dense=True)
    assert set(t) == {"ratio_ok", "rss_ok", "cold_ok", "dense_ok"} and t["cold_ok"] is None
    c = P.bench_compare(Path(m["cloud"]), ses / "reference" / "cmm_profiles.csv", work, repeats=1, cold=False)
    assert c["reference_points_used"] > 10 and math.isfinite(c["ratio_whole_over_in_process"])
    assert c["peak_rss_mb"] > 50
    df = P.table([dict(m, command="measure", session="tiny"), dict(c, command="compare", session="tiny")])
    assert list(df["command"]) == ["measure", "compare"] and df["per_s_whole"].iloc[0] > 0


def test_measure_through_a_resident_process(P, tiny):
    root, ses = tiny
    work = root / "work_resident"
    work.mkdir(parents=True, exist_ok=True)
    sock = P.start_resident(work)
    try:
        m = P.bench_measure(ses, work, step=2, repeats=1, cold=False, resident=sock)
    finally:
        P.stop_resident(sock)
    assert len(m["resident_runs_s"]) == 1 and m["resident_warm_s"] > 0
    assert math.isfinite(m["ratio_resident_over_in_process"])
    assert m["peak_rss_resident_mb"] > 50  # the forked run's own peak, not the client's few MB
    assert m["points"] == m["cloud_points_cli"]
    assert "ratio_resident_ok" in P.judge(m, dense=True)
