"""Statistics of the comparison (tables 6.1–6.4, tolerance bands, §6.5) against hand-computed values."""

import numpy as np
import pytest

from dapuzzo_nb.compare import (
    consistency_table,
    distance_stats,
    surface_to_surface,
    table_6_1,
    table_6_2,
    table_6_3,
    table_6_4,
    tolerance_bands,
)
from dapuzzo_nb.compare.analytic import sphere_cap
from dapuzzo_nb.compare.stats import histogram, precision_summary
from dapuzzo_nb.errors import InputError

D = np.array([-0.3, -0.1, 0.0, 0.05, 0.15, 0.4, 1.2])


def test_distance_stats_values():
    s = distance_stats(D)
    assert s.n == 7
    assert s.mean_mm == pytest.approx(1.4 / 7)
    assert s.std_mm == pytest.approx(np.sqrt(((D - 0.2) ** 2).sum() / 6))
    assert (s.min_mm, s.max_mm) == (-0.3, 1.2)
    assert s.rms_mm == pytest.approx(np.sqrt((D**2).mean()))
    with pytest.raises(InputError, match="empty overlap"):
        distance_stats([])
    with pytest.raises(InputError, match="NaN"):
        distance_stats([0.1, np.nan])


def test_table_6_2_and_6_3_layout_and_values():
    t = table_6_2(D)
    assert list(t.index) == ["error", "absolute error"]
    assert list(t.columns) == ["average", "std.dev.", "min", "max"]
    assert t.loc["error", "min"] == -0.3
    assert t.loc["absolute error", "average"] == pytest.approx(np.abs(D).mean())
    assert t.loc["absolute error", "min"] == 0.0
    t3 = table_6_3(D)
    assert t3.loc["absolute error", "max"] == 1.2
    assert t3.loc["absolute error", "std.dev."] == pytest.approx(np.abs(D).std(ddof=1))


def test_tolerance_bands_shares():
    b = tolerance_bands(D)
    # |D| = 0.3 0.1 0 0.05 0.15 0.4 1.2 -> within 0.1: 3, 0.2: 4, 0.5: 6 of 7
    assert list(b["n_within"]) == [3, 4, 6]
    np.testing.assert_allclose(b["share_%"], [300 / 7, 400 / 7, 600 / 7])
    with pytest.raises(InputError, match="bands"):
        tolerance_bands(D, bands_mm=(0.0,))


def test_table_6_1_blunder_split():
    s = np.array([0.1, 0.2, 0.3, 2.0, 9.0])
    row = precision_summary(s, blunder_mm=1.5)
    assert row["points"] == 5 and row["blunders"] == 2
    assert row["sigma_mean"] == pytest.approx(11.6 / 5)
    assert row["sigma_mean_ok"] == pytest.approx(0.2)
    assert row["max_sigma_ok"] == 0.3 and row["max_sigma"] == 9.0
    t = table_6_1({"1 pixel": s, "2 pixels": s[:3]})
    assert list(t.index) == ["1 pixel", "2 pixels"]
    assert t.loc["2 pixels", "blunders"] == 0


def test_histogram_counts_all_values():
    counts, edges = histogram(D, bin_width_mm=0.1)
    assert counts.sum() == len(D)
    np.testing.assert_allclose(np.diff(edges), 0.1)
    assert edges[0] <= D.min() and edges[-1] >= D.max()


def test_consistency_table_side_by_side():
    t = consistency_table(0.18, 0.21, 0.2)
    assert list(t["ours [mm]"]) == [0.18, 0.21, 0.2]
    assert list(t["thesis [mm]"]) == [0.19, 0.20, 0.20]
    assert np.isnan(consistency_table(0.18, None, 0.2)["ours [mm]"].iloc[1])


def test_surface_to_surface_table_6_4():
    # a sparser cloud on the same sphere, 0.1 mm outside it: every distance is 0.1 mm up to the facet error
    dense = sphere_cap(20.0, 1.0, 0.4)
    sparse = sphere_cap(20.1, 0.8, 1.5)
    s = surface_to_surface(sparse, dense)
    assert s.n_points == len(sparse) and s.n_used == len(sparse)
    assert s.mean_mm == pytest.approx(0.1, abs=0.005)
    assert s.signed_mean_mm == pytest.approx(0.1, abs=0.005)  # the sparse cloud lies in front (outside)
    # the thesis's 3nn planes are extrapolated where the three closest points do not surround the point
    assert s.std_mm < 0.005 and s.max_mm < 0.11
    t = table_6_4({"2 pixels": s})
    assert list(t.columns) == ["points", "average distance", "std. dev.", "maximal distance"]
    assert t.loc["2 pixels", "points"] == len(sparse)


def test_with_thesis_puts_published_values_beside_ours():
    from dapuzzo_nb.compare.stats import with_thesis

    t = with_thesis("6.2", table_6_2(D))
    assert t.loc["absolute error", ("thesis", "average")] == 0.20
    assert t.loc["error", ("thesis", "min")] == -1.13
    assert t.loc["error", ("ours", "min")] == -0.3
    s = surface_to_surface(sphere_cap(20.1, 0.8, 1.5), sphere_cap(20.0, 1.0, 0.4))
    t4 = with_thesis("6.4", table_6_4({"2 pixels": s, "5 pixels": s}))
    assert t4.loc["2 pixels", ("thesis", "maximal distance")] == 0.99
    assert np.isnan(t4.loc["5 pixels", ("thesis", "points")])
    t1 = with_thesis("6.1", table_6_1({"1 pixel": np.array([0.1, 0.3, 2.0])}))
    assert t1.loc["1 pixel", ("thesis", "blunders")] == 476 and t1.loc["1 pixel", ("ours", "blunders")] == 1
    with pytest.raises(InputError, match="name"):
        with_thesis("7.1", t)
