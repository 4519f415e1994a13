"""Velocity and acceleration of trajectories (central differences, one-sided ends, propagated σ) against
exact analytic motion and a Monte Carlo of the noise."""

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.status import TRACK_SEARCH_FAILED
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.kinematics import add_kinematics, finite_differences, kinematics_summary


def _quadratic_table(frames, x0=(1.0, 2.0, 3.0), v0=(0.5, -1.0, 2.0), a=(0.2, 0.0, -0.4), point_id=0):
    f = np.asarray(frames, float)
    xyz = np.asarray(x0) + np.outer(f, v0) + 0.5 * np.outer(f**2, a)
    return pd.DataFrame(
        {"point_id": point_id, "frame": np.asarray(frames, int), "X": xyz[:, 0], "Y": xyz[:, 1], "Z": xyz[:, 2]}
    )


def test_central_differences_are_exact_for_quadratic_motion():
    tab = _quadratic_table(range(10))
    k = add_kinematics(tab)
    v_true = np.array([0.5, -1.0, 2.0]) + np.outer(np.arange(10), [0.2, 0.0, -0.4])
    inner = slice(1, 9)
    assert np.allclose(k[list(T.VELOCITY)].to_numpy()[inner], v_true[inner], atol=1e-12)
    assert np.allclose(k[list(T.ACCELERATION)].to_numpy()[inner], [0.2, 0.0, -0.4], atol=1e-12)
    # one-sided at the ends (the velocity half a frame inside), acceleration NaN there
    assert np.allclose(k[list(T.VELOCITY)].to_numpy()[0], v_true[0] + 0.5 * np.array([0.2, 0.0, -0.4]))
    assert np.allclose(k[list(T.VELOCITY)].to_numpy()[-1], v_true[-1] - 0.5 * np.array([0.2, 0.0, -0.4]))
    assert np.isnan(k[list(T.ACCELERATION)].to_numpy()[[0, -1]]).all()
    assert np.allclose(k[T.SPEED], np.linalg.norm(k[list(T.VELOCITY)].to_numpy(), axis=1))


def test_gaps_and_end_rows_end_a_trajectory_and_per_second_units():
    a = _quadratic_table([0, 1, 2, 5, 6, 7])  # a gap between 2 and 5: two trajectories
    end = pd.DataFrame({"point_id": [0], "frame": [8], "X": [np.nan], "Y": [np.nan], "Z": [np.nan]})
    tab = pd.concat([a, end], ignore_index=True)
    tab["status"] = 0
    tab.loc[tab.index[-1], "status"] = TRACK_SEARCH_FAILED
    k = add_kinematics(tab, frame_rate_hz=50.0)
    acc = k[list(T.ACCELERATION)].to_numpy()
    assert np.isnan(acc[[0, 2, 3, 5, 6]]).all() and np.isfinite(acc[[1, 4]]).all()
    assert np.isnan(k[list(T.VELOCITY)].to_numpy()[6]).all()  # the end row
    assert np.allclose(k["VX_mm_s"].to_numpy()[:6], 50 * k["VX"].to_numpy()[:6])
    assert np.allclose(k["AZ_mm_s2"].to_numpy()[[1, 4]], 2500 * -0.4)
    assert np.allclose(k[T.TIME], k["frame"] / 50.0)
    assert "VX" not in tab.columns  # input untouched


def test_propagated_sigma_matches_monte_carlo():
    rng = np.random.default_rng(3)
    sig = np.array([0.1, 0.3, 0.2])
    n_traj, n_fr = 4000, 5
    pid = np.repeat(np.arange(n_traj), n_fr)
    fr = np.tile(np.arange(n_fr), n_traj)
    xyz = rng.standard_normal((len(pid), 3)) * sig
    cov = np.zeros((len(pid), 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = sig**2
    res = finite_differences(T.segment_ids(pid, fr), xyz, cov)
    inner = fr == 2
    assert np.allclose(res["v"][inner].std(axis=0), np.sqrt(res["var_v"][inner][0]), rtol=0.05)
    assert np.allclose(np.sqrt(res["var_v"][inner][0]), sig * np.sqrt(0.5))  # (Σ+Σ)/4
    assert np.allclose(np.sqrt(res["var_a"][inner][0]), sig * np.sqrt(6.0))  # Σ + 4Σ + Σ
    assert np.allclose(res["a"][inner].std(axis=0), sig * np.sqrt(6.0), rtol=0.05)
    first = fr == 0
    assert np.allclose(np.sqrt(res["var_v"][first][0]), sig * np.sqrt(2.0))
    assert np.allclose(res["v"][first].std(axis=0), sig * np.sqrt(2.0), rtol=0.05)
    tab = pd.DataFrame(
        {
            "point_id": pid,
            "frame": fr,
            "X": xyz[:, 0],
            "Y": xyz[:, 1],
            "Z": xyz[:, 2],
            "sigma_X": sig[0],
            "sigma_Y": sig[1],
            "sigma_Z": sig[2],
        }
    )
    k = add_kinematics(tab)
    assert np.allclose(k["sigma_VY"].to_numpy()[fr == 2], sig[1] * np.sqrt(0.5))
    assert np.allclose(k["sigma_AZ"].to_numpy()[fr == 2], sig[2] * np.sqrt(6.0))


def test_summary_and_bad_input():
    tab = _quadratic_table(range(6))
    s = kinematics_summary(tab, frame_rate_hz=10)
    assert s.loc["velocity [mm/frame]", "n"] == 6 and s.loc["acceleration [mm/frame²]", "n"] == 4
    assert np.isclose(s.loc["acceleration [mm/s²]", "max"], 100 * s.loc["acceleration [mm/frame²]", "max"])
    with pytest.raises(InputError, match="frame_rate_hz must be > 0"):
        add_kinematics(tab, frame_rate_hz=0)
    with pytest.raises(InputError, match="missing column"):
        add_kinematics(tab.drop(columns="Z"))
    with pytest.raises(InputError, match="empty"):
        add_kinematics(tab.iloc[:0])
    bad = tab.copy()
    bad.loc[2, "X"] = np.nan
    with pytest.raises(InputError, match="NaN or infinite X, Y, Z"):
        add_kinematics(bad)
