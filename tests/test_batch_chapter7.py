"""Tables 7.1-7.3 of the thesis for our sequences, beside the thesis's rows; the per-frame body tracking table."""

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.batch.chapter7 import beside_thesis, body_tracking_table, table_7_1, table_7_2
from dapuzzo_nb.errors import InputError


def test_table_7_1_and_7_2_on_the_thesis_columns():
    t1 = table_7_1("pitch", (640, 480), 3, 8, 2, [10000, 10400, 9800])
    assert t1.iloc[0].to_dict() == {
        "sequence": "pitch",
        "width_px": 640,
        "height_px": 480,
        "images": 3,
        "frames": 8,
        "pixel_shift_px": 2,
        "matched_points": 10067,
    }
    sigma = np.r_[np.full(90, 1.0), np.full(10, 6.0)]
    t2 = table_7_2("pitch", sigma).iloc[0]
    assert t2.points == 100 and t2.ignored_points == 10 and t2.sigma_max_mm == 6.0
    assert t2["sigma_mean_mm"] == pytest.approx(1.5) and t2["sigma_mean_lt4.0_mm"] == pytest.approx(1.0)
    both = beside_thesis("7.2", table_7_2("pitch", sigma))
    assert list(both.source) == ["thesis", "ours"] and both.loc[0, "sequence"] == "Baseball"
    assert beside_thesis("7.1", t1).shape == (3, 8)
    with pytest.raises(InputError, match="lacks the columns"):
        beside_thesis("7.2", table_7_2("pitch", sigma, limit_mm=3.0))  # other limit, other column names
    with pytest.raises(InputError):
        table_7_1("x", (640, 480), 3, 8, 2, [])


def test_body_tracking_table_counts_errors_and_the_tracked_share():
    frames = np.repeat([0, 1], 4)
    errors = pd.DataFrame(
        {
            "frame": frames,
            "error_mm": [0.5, 1.0, 1.5, np.nan, 0.4, 0.8, np.nan, 9.0],
            "on_body": [True, True, True, False, True, True, True, False],
            "judged": [True, True, True, False, True, True, False, False],
        }
    )
    table = pd.DataFrame({"point_id": np.tile(np.arange(4), 2), "frame": frames, "status": 0})
    out = body_tracking_table(errors, table, {0: 48, 1: 36}, pixel_shift=2)
    assert out.loc[0, "body_points"] == 3 and out.loc[1, "body_points"] == 3
    assert out.loc[0, "median_error_mm"] == 1.0 and out.loc[1, "median_error_mm"] == pytest.approx(0.6)
    assert out.loc[0, "body_tracked_share"] == pytest.approx(3 * 4 / 48) and out.loc[1, "body_tracked_share"] == 1 / 3
