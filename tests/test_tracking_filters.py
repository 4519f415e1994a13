"""Trajectory filters (thesis 7.2.2, 7.5.4) against known labels: exact cuts on small fields, precision and
recall on the synthetic head and the articulated arm (both tuned on), a slow, noisier head with twice the drift
(held out), scale invariance, bad input."""

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.false_tracks import inject_errors, recall_by_size, removal_scores
from dapuzzo_nb.synth.trajectories import TrackingNoise, arm_trajectories, head_trajectories
from dapuzzo_nb.thesis_tables import load
from dapuzzo_nb.tracking import local_motion as LM
from dapuzzo_nb.tracking.filter_thresholds import suggestions_table, tail_fence, tukey_fence
from dapuzzo_nb.tracking.filters import (
    UniformityFilterOptions,
    VelocityFilterOptions,
    filter_trajectories,
    table_7_3,
)

V = np.array([1.0, 0.0, 0.5])  # mm/frame


def _field(frames=12, n=12, spacing=2.0, noise=0.01, seed=0):
    """n × n points on a plane translating uniformly by V per frame, white noise σ = noise."""
    rng = np.random.default_rng(seed)
    gx, gz = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    p0 = np.column_stack([gx.ravel(), np.zeros(n * n), gz.ravel()])
    rows = []
    for i, p in enumerate(p0):
        for f in range(frames):
            rows.append((i, f, *(p + f * V + rng.standard_normal(3) * noise)))
    tab = pd.DataFrame(rows, columns=["point_id", "frame", "X", "Y", "Z"])
    for c in ("sigma_X", "sigma_Y", "sigma_Z"):
        tab[c] = noise
    tab["status"] = 0
    return tab


def _rows(tab, pid, frames):
    return tab.index[(tab.point_id == pid) & tab.frame.isin(frames)]


def test_velocity_filter_truncates_at_a_jump_and_min_frames_removes_short():
    tab = _field()
    tab.loc[_rows(tab, 40, range(6, 12)), "X"] += 50.0  # a gross jump between frames 5 and 6
    short = pd.DataFrame(
        {
            "point_id": 999,
            "frame": [3, 4],
            "X": 0.0,
            "Y": 0.0,
            "Z": 0.0,
            "status": 0,
            "sigma_X": 0.01,
            "sigma_Y": 0.01,
            "sigma_Z": 0.01,
        }
    )
    tab = pd.concat([tab, short], ignore_index=True)
    for vel in (VelocityFilterOptions(max_velocity=5.0, max_acceleration=5.0), VelocityFilterOptions()):
        res = filter_trajectories(tab, vel, None)
        t = res.table
        gone = t.index[res.removed]
        assert set(zip(t.point_id[gone], t.frame[gone])) == {(40, f) for f in range(5, 12)} | {(999, 3), (999, 4)}
        cut = res.cuts.set_index("point_id")
        assert cut.loc[40, "frame"] == 5 and cut.loc[40, "status"] in (S.FILTER_VELOCITY, S.FILTER_ACCELERATION)
        assert cut.loc[999, "status"] == S.FILTER_MIN_FRAMES
    # derived: the fence is shown with the statistics it comes from (thesis 7.5.4.1)
    sug = res.suggestions["velocity"]["max_velocity"]
    assert sug["max"] > sug["suggested"] > sug["p99"] > sug["median"] > 0
    # the schema's end row: the first removed frame keeps the filter status with NaN positions
    out = res.filtered()
    end = out[(out.point_id == 40) & (out.frame == 5)]
    assert len(end) == 1 and end["status"].item() in (S.FILTER_VELOCITY, S.FILTER_ACCELERATION)
    assert end[["X", "Y", "Z"]].isna().all(axis=None)
    assert not ((out.point_id == 40) & (out.frame > 5)).any() and not (out.point_id == 999).any()
    # without a status column: removed rows dropped, columns unchanged
    plain = tab.drop(columns=["status"])
    res2 = filter_trajectories(plain, VelocityFilterOptions(max_velocity=5.0, max_acceleration=5.0), None)
    assert list(res2.filtered().columns) == list(plain.columns) and len(res2.filtered()) == len(plain) - 9


def test_uniformity_grid_follows_the_thesis_and_neighbours_also_checks_stationary_points():
    tab = _field()
    turn = _rows(tab, 50, range(6, 12))
    k = np.arange(1, 7)[:, None]
    tab.loc[turn, ["X", "Y", "Z"]] = tab.loc[_rows(tab, 50, [5]), ["X", "Y", "Z"]].to_numpy() + k * np.array(
        [0.0, 1.118, 0.0]
    )  # same speed, perpendicular direction from frame 6
    still = tab.point_id == 77
    tab.loc[still, ["X", "Y", "Z"]] = tab.loc[_rows(tab, 77, [0]), ["X", "Y", "Z"]].to_numpy()  # never moves
    opts = dict(voxel_size=8.0, min_density=5, min_velocity=0.2, max_difference_pct=30.0, max_angle_deg=20.0)
    res = filter_trajectories(tab, None, UniformityFilterOptions(**opts, method="grid"))
    cut = res.cuts.set_index("point_id")
    assert set(cut.index) == {50}
    assert cut.loc[50, "frame"] == 5 and cut.loc[50, "status"] == S.FILTER_UNIFORMITY_ANGLE
    assert 20 < cut.loc[50, "value"] < 60
    assert not res.removed[(res.table.point_id == 77).to_numpy()].any()  # stationary: not checked (thesis)
    res_n = filter_trajectories(tab, None, UniformityFilterOptions(**opts, method="neighbours"))
    cut_n = res_n.cuts[res_n.cuts["filter"] == "uniformity"].set_index("point_id")
    assert set(cut_n.index) == {50, 77}
    assert cut_n.loc[50, "frame"] == 5 and cut_n.loc[77, "frame"] == 1  # frame 0 has no central velocity
    # what remains of 77 (frame 0) is shorter than min frame: removed too
    assert res_n.removed[(res_n.table.point_id == 77).to_numpy()].all()
    # the correct trajectories are untouched by both
    correct = ~res.table.point_id.isin([50, 77]).to_numpy()
    assert not res.removed[correct].any() and not res_n.removed[correct].any()


@pytest.fixture(scope="module")
def head_set():
    st = head_trajectories(20, 1200, seed=0)
    return st, inject_errors(st, fraction=0.1, seed=10)


@pytest.fixture(scope="module")
def arm_set():
    st = arm_trajectories(30, 1200, seed=1)
    return st, inject_errors(st, fraction=0.1, seed=11)


def test_injected_errors_removed_on_the_head(head_set):
    _, inj = head_set
    res = filter_trajectories(inj.table)
    sc = removal_scores(res.removed, inj)
    frac = sc["fraction_removed"]
    assert sc.attrs["recall"] >= 0.96  # 97.4 % here; the target: >= 95 % of the false point-frames
    for kind in ("jump", "frozen", "erratic"):
        assert frac[kind] >= 0.98, (kind, frac[kind])
    assert frac["correct: in clean trajectories"] <= 0.003
    assert frac["correct: in injected trajectories"] <= 0.07  # the cut lands on the frame of the error
    assert frac["correct: input shorter than min frame"] == 1.0  # min frame 3 (by design)
    assert frac["correct"] <= 0.018  # the target: <= 2 %
    assert sc.attrs["precision"] >= 0.75
    # slips: the small ones are below the per-frame detection limit, the large ones are found
    rb = recall_by_size(res.removed, inj).set_index(["kind", "size_px"])
    assert rb.loc[("slip", "(1.0, 2.0]"), "recall"] >= 0.9


def test_injected_errors_removed_on_the_arm(arm_set):
    _, inj = arm_set
    res = filter_trajectories(inj.table)
    sc = removal_scores(res.removed, inj)
    frac = sc["fraction_removed"]
    # 96.4 % on this 30-frame set (97.3 % on 3 x 40 frames, docs); 92.4 % with the neighbours' median also in the
    # window test and the cut placement (a bending arm's velocity gradient hid the slips in the spread)
    assert sc.attrs["recall"] >= 0.95
    for kind in ("jump", "frozen", "erratic"):
        assert frac[kind] >= 0.95, (kind, frac[kind])
    assert frac["correct: in clean trajectories"] <= 0.008
    assert frac["correct"] <= 0.018
    # the thesis's grid filter with its derived thresholds removes far more correct rows (docs)
    grid = filter_trajectories(inj.table, uniformity=UniformityFilterOptions(method="grid"))
    sg = removal_scores(grid.removed, inj)
    assert sg.attrs["false_positive_rate"] > 2 * sc.attrs["false_positive_rate"]


def test_injected_errors_removed_on_a_slow_noisy_head_held_out():
    noise = TrackingNoise(sigma_px=0.2, drift_px=0.06)  # twice the noise and the drift, half the speed
    inj = inject_errors(head_trajectories(20, 1200, speed=0.5, noise=noise, seed=3), fraction=0.1, seed=12)
    sc = removal_scores(filter_trajectories(inj.table).removed, inj)
    frac = sc["fraction_removed"]
    assert sc.attrs["recall"] >= 0.93  # 94.4 % here, 96.5 % on 3 x 30 frames (docs)
    assert frac["correct"] <= 0.02 and frac["correct: in clean trajectories"] <= 0.003


def test_scale_free_same_cuts_in_metres():
    a = inject_errors(arm_trajectories(20, 500, seed=2), fraction=0.1, seed=3)
    b = inject_errors(arm_trajectories(20, 500, seed=2, scale=0.001), fraction=0.1, seed=3)
    ra, rb = filter_trajectories(a.table), filter_trajectories(b.table)
    assert ra.removed.sum() > 0 and np.array_equal(ra.removed, rb.removed)
    va, vb = ra.thresholds["uniformity"], rb.thresholds["uniformity"]
    assert np.isclose(va["voxel_size"] * 1e-3, vb["voxel_size"]) and np.isclose(va["noise_scale"], vb["noise_scale"])
    st = suggestions_table(rb)
    assert {"max_velocity", "voxel_size", "min_velocity", "noise_scale"} <= set(st["parameter"])


def test_table_7_3_and_fences():
    tab = _field(frames=8, n=6)
    res = filter_trajectories(tab)
    t73 = table_7_3(tab, res, name="field")
    assert list(t73.columns) == ["sequence"] + list(load("7.3").columns[1:])
    row = t73.iloc[0]
    assert row["frames"] == 8 and row["trajectories"] == 36 and np.isclose(row["per_frame"], 36)
    assert np.isclose(row["length_frames"], 8)
    x = np.r_[np.zeros(50), np.ones(50)]
    assert tukey_fence(x) == 4.0 and tail_fence(np.arange(101.0)) == 99 + 3 * 49


def test_bad_input_is_one_clear_message():
    tab = _field(frames=6, n=6)
    with pytest.raises(InputError, match="empty"):
        filter_trajectories(tab.iloc[:0])
    with pytest.raises(InputError, match="missing column"):
        filter_trajectories(tab.drop(columns=["Y"]))
    bad = tab.copy()
    bad.loc[3, "Z"] = np.nan
    with pytest.raises(InputError, match="NaN or infinite"):
        filter_trajectories(bad)
    with pytest.raises(InputError, match="max_velocity must be > 0"):
        VelocityFilterOptions(max_velocity=0)
    with pytest.raises(InputError, match="max_angle_deg must be > 0"):
        UniformityFilterOptions(max_angle_deg=-5)
    with pytest.raises(InputError, match="min_frames must be > 0"):
        VelocityFilterOptions(min_frames=0)
    with pytest.raises(InputError, match="not smaller than the scene"):
        filter_trajectories(tab, None, UniformityFilterOptions(voxel_size=1e4))
    with pytest.raises(InputError, match="nothing to do"):
        filter_trajectories(tab, None, None)
    with pytest.raises(InputError, match="uniformity method"):
        UniformityFilterOptions(method="voxels")


def test_neighbours_cuts_a_jump_where_it_happens_and_finds_a_slow_slip_over_the_window():
    tab = _field(frames=14, n=14)
    tab.loc[_rows(tab, 40, range(6, 14)), "X"] += 0.3  # a jump of 30 sigma between frames 5 and 6
    slip = _rows(tab, 100, range(4, 14))
    tab.loc[slip, "Z"] += 0.015 * np.arange(1, 11)  # 1.5 sigma per frame: below the per-frame test
    res = filter_trajectories(tab, None)  # the uniformity filter alone (the velocity filter is the thesis's)
    cut = res.cuts[res.cuts["filter"] == "uniformity"].set_index("point_id")
    # the central velocity at frame 5 holds the jump, but the step 4 -> 5 agrees with the neighbours: frame 5 is kept
    assert cut.loc[40, "frame"] == 6 and cut.loc[40, "status"] == S.FILTER_UNIFORMITY_NEIGHBOURS
    kept40 = res.table.loc[~res.removed & (res.table.point_id == 40).to_numpy(), "frame"]
    assert list(kept40) == list(range(6))
    # the slip is found by the window test (drift_window frames), which the per-frame test alone misses, and the
    # cut is dated back to the onset (3 σ off at frame 5): without the dating it landed at frames 8-13
    assert cut.loc[100, "status"] == S.FILTER_UNIFORMITY_DRIFT and 4 <= cut.loc[100, "frame"] <= 6
    assert cut.loc[100, "detected_frame"] > cut.loc[100, "frame"] and cut.loc[40, "detected_frame"] == 5
    other = res.cuts[res.cuts["filter"] != "uniformity"]
    assert (other["detected_frame"] == other["frame"]).all()
    kept100 = res.table.loc[~res.removed & (res.table.point_id == 100).to_numpy(), "frame"]
    assert list(kept100) == list(range(cut.loc[100, "frame"]))
    off = filter_trajectories(tab, None, UniformityFilterOptions(drift_window=0))
    assert 100 not in set(off.cuts["point_id"])
    assert set(cut.index) == {40, 100}


def test_neighbours_noise_test_uses_the_full_covariance():
    # pure noise, depth 4x worse determined than the other axes (as a forward intersection gives)
    rng = np.random.default_rng(3)
    tab = _field(frames=12, n=20, noise=0.0)
    sig = np.array([0.01, 0.04, 0.01])
    tab[["X", "Y", "Z"]] += rng.standard_normal((len(tab), 3)) * sig
    tab["sigma_X"], tab["sigma_Y"], tab["sigma_Z"] = sig
    res = filter_trajectories(tab, uniformity=UniformityFilterOptions(drift_window=0, support=0))
    cut = res.cuts[res.cuts["filter"] == "uniformity"]
    # nominal: 1 % of the trajectories; a test on |v - m|^2 over the mean variance would cut ~13 % of them
    assert len(cut) <= 0.02 * 400


def test_neighbours_support_keeps_points_that_move_with_their_own_part():
    # a narrow part sliding past a wide one (a forearm past the body): its points have more neighbours on the
    # other part than on their own, and every point moves with its own part
    tab = _field(frames=10, n=16)
    x0 = tab.groupby("point_id")["X"].transform("first")
    strip = (x0 > 15.0) & (x0 < 17.0)  # one column of the grid
    tab.loc[strip, "Y"] += 0.2 * tab.loc[strip, "frame"]
    res = filter_trajectories(tab)
    assert not res.removed.any()
    bare = filter_trajectories(tab, uniformity=UniformityFilterOptions(support=0))
    assert bare.removed.any()  # without the support rule the points along the border are cut


def test_neighbours_options_check_themselves():
    with pytest.raises(InputError, match="drift_window must be > 0"):
        UniformityFilterOptions(drift_window=-1)
    with pytest.raises(InputError, match="support must be an integer"):
        UniformityFilterOptions(support=1.5)
    with pytest.raises(InputError, match="drift_factor must be > 0"):
        UniformityFilterOptions(drift_factor=0)
    assert UniformityFilterOptions(drift_window=None).drift_window == 0


def _door(frames=12, n=16, spacing=2.0, noise=0.01, omega=0.02, seed=0):
    """n × n points on the plane Y = 0 turning like a door about the Z axis (velocity along Y grows with X: a
    gradient of ``omega`` per frame, 0.6 per frame across the plate at the defaults), white noise σ = noise."""
    rng = np.random.default_rng(seed)
    gx, gz = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    x, z = gx.ravel(), gz.ravel()
    rows = []
    for i in range(n * n):
        for f in range(frames):
            a = omega * f
            p = np.array([x[i] * np.cos(a), x[i] * np.sin(a), z[i]]) + rng.standard_normal(3) * noise
            rows.append((i, f, *p))
    tab = pd.DataFrame(rows, columns=["point_id", "frame", "X", "Y", "Z"])
    for c in ("sigma_X", "sigma_Y", "sigma_Z"):
        tab[c] = noise
    tab["status"] = 0
    return tab


def test_local_reference_follows_a_velocity_gradient():
    # a turning plate: the neighbours' velocities differ by the gradient times their distance; the linear model
    # in the tangent plane predicts the point's own velocity to the noise, the median is off by the gradient
    tab = _door(frames=3, noise=1e-3)
    f1 = tab[tab.frame == 1].sort_values("point_id")
    v = (
        tab[tab.frame == 2].sort_values("point_id")[list("XYZ")].to_numpy()
        - tab[tab.frame == 0].sort_values("point_id")[list("XYZ")].to_numpy()
    ) / 2
    x = f1[list("XYZ")].to_numpy()
    from scipy.spatial import cKDTree

    _, nb = cKDTree(x).query(x, k=11)
    nb = nb[:, 1:]
    m, spread2, ref_var, have = LM.local_reference(x, v, nb, 10)
    med, spread2_med, _, _ = LM.local_reference(x, v, nb, 10, linear=False)
    edge = (x[:, 0] < 1.0) | (x[:, 0] > 29.0) | (x[:, 2] < 1.0) | (x[:, 2] > 29.0)
    err = np.linalg.norm(m - v, axis=1)
    # to the noise (velocity σ 0.7e-3 per axis) for a linear field, the boundary included
    assert err.max() < 4e-3 and np.sqrt(np.median(spread2)) < 2e-3
    assert np.median(np.linalg.norm(med - v, axis=1)[edge]) > 0.01  # the median is biased at the boundary
    assert np.sqrt(np.median(spread2_med)) > 0.02  # and sees the gradient as spread
    assert (have == 10).all() and (ref_var > 0).all() and (ref_var < 1).all()


def test_neighbours_find_a_slow_slip_on_a_turning_plate():
    # a slip of 0.1 per frame (10 σ of the noise) on a plate whose velocity changes by 0.08 per frame between
    # neighbours 2 apart: with the neighbours' median as the reference (in every test, the previous version) the
    # slip hides in their spread and nothing is cut; the linear model of the window test finds it after a few
    # frames and dates the cut back to the onset, the linear model in the per-frame test (velocity_model="linear")
    # finds it at its onset; nothing else is cut
    tab = _door(frames=14, omega=0.04)
    slip = _rows(tab, 120, range(5, 14))
    tab.loc[slip, "X"] += 0.1 * (tab.loc[slip, "frame"] - 4)
    for model, frames, status in (
        ("median", [5, 6], S.FILTER_UNIFORMITY_DRIFT),
        ("linear", [5], S.FILTER_UNIFORMITY_NEIGHBOURS),
    ):
        res = filter_trajectories(tab, uniformity=UniformityFilterOptions(velocity_model=model))
        cut = res.cuts[res.cuts["filter"] == "uniformity"].set_index("point_id")
        assert set(cut.index) == {120}, model
        assert cut.loc[120, "frame"] in frames and cut.loc[120, "status"] == status, model
    with pytest.raises(InputError, match="velocity_model must be one of median, linear"):
        UniformityFilterOptions(velocity_model="mean")
