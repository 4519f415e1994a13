"""The code behind the tracking figures of docs/tracking.md (bench/track.py) on the small head sequence: the
judging against the truth, our tracker and the OpenCV LK peer report what the tables show (not timings)."""

import numpy as np


def test_bench_track_judges_ours_and_lk_against_the_truth(head_sequence, bench):
    b = bench("track")
    s, cloud = head_sequence
    res, table = b.ours(s, cloud, "reference", "0:4", "centre")
    j = b.judge(table, s, "centre", 5)
    assert res["point_frames"] == int((table.status == 0).sum()) and res["point_frames_per_s_tracking"] > 0
    assert 0.0 < j["median_mm"] < 0.3 and j["p95_mm"] >= j["median_mm"] and 0.0 <= j["blunders_pct"] < 5.0
    assert j["density_last_over_first"] > 0.9 and 4.0 <= j["mean_length_frames"] <= 5.0
    assert sorted(j["median_error_per_frame_mm"]) == [0, 1, 2, 3, 4]
    lk, lk_table = b.lk_peer(s, cloud, [0, 1, 2, 3, 4], "centre")
    jl = b.judge(lk_table, s, "centre", 5)
    assert lk["point_frames"] > 0 and np.isfinite(jl["median_mm"]) and jl["mean_length_of_sequence"] <= 1.0
    # LK starts from the same cloud: its first points are those of ours seen in two cameras, re-intersected
    n0 = lambda t: int(((t.frame == 0) & (t.status == 0)).sum())  # noqa: E731
    assert 0.9 * n0(table) <= n0(lk_table) <= n0(table)
    assert abs(jl["median_error_per_frame_mm"][0] / j["median_error_per_frame_mm"][0] - 1.0) < 0.1
