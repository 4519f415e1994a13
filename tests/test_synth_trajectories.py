"""Synthetic trajectory generators: material points stay on the moving surfaces, joints keep their segment
lengths, the noise matches its σ, and injected errors carry the right labels."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.false_tracks import ERROR_KINDS, inject_errors, removal_scores
from dapuzzo_nb.synth.head import DummyHead
from dapuzzo_nb.synth.head_motion import frame_motion
from dapuzzo_nb.synth.trajectories import ArmMotion, arm_trajectories, head_trajectories
from dapuzzo_nb.tracking import table as T


def test_head_material_points_are_surface_points_of_each_frame():
    st = head_trajectories(12, 300, seed=0)
    tab = st.table
    assert set(tab.columns) >= {"point_id", "frame", "X", "Y", "Z", "sigma_X", "status", "origin"}
    T.validate_table(tab)
    for f in (0, 5, 11):
        m = frame_motion(f, 12)
        head = DummyHead().rest().replace(mouth_open=m["mouth_open"]).with_pose(m["rotation"], m["translation_mm"])
        r = (tab["frame"].to_numpy() == f) & st.tracked
        assert np.abs(head.signed_distance(st.truth[r])).max() < 1e-6
    # noise: white + drift around the truth, σ as written in the table
    err = tab.loc[st.tracked, ["X", "Y", "Z"]].to_numpy() - st.truth[st.tracked]
    white = err - st.drift[st.tracked]
    assert np.allclose(white.std(axis=0) / np.median(st.sigma[st.tracked], axis=0), 1.0, atol=0.15)
    assert 0.4 < st.px_mm < 0.6  # the validation triplet's ≈ 0.5 mm per pixel
    # lost trajectories end with a status row, refills carry origin 1
    ends = tab[~st.tracked]
    assert len(ends) > 0 and ends[["X", "Y", "Z"]].isna().all(axis=None) and (ends["status"] > 0).all()
    assert set(tab["origin"]) == {0, 1}


def test_arm_joints_keep_segment_lengths_and_points_lie_on_the_cylinders():
    st = arm_trajectories(15, 400, seed=0)
    mo = ArmMotion()
    j = st.joints().pivot(index="frame", columns="joint")
    se = np.linalg.norm(
        j.xs("elbow", axis=1, level=1).to_numpy() - j.xs("shoulder", axis=1, level=1).to_numpy(), axis=1
    )
    ew = np.linalg.norm(j.xs("wrist", axis=1, level=1).to_numpy() - j.xs("elbow", axis=1, level=1).to_numpy(), axis=1)
    assert np.allclose(se, mo.upper_length_mm) and np.allclose(ew, mo.fore_length_mm)
    jt = st.joints()
    r = st.tracked & (st.table["frame"].to_numpy() == 7)
    S = jt[(jt.frame == 7) & (jt.joint == "shoulder")][["X", "Y", "Z"]].to_numpy()[0]
    E = jt[(jt.frame == 7) & (jt.joint == "elbow")][["X", "Y", "Z"]].to_numpy()[0]
    upper = r & (st.material[:, 0] < 0.5)
    axis = (E - S) / np.linalg.norm(E - S)
    d = st.truth[upper] - S
    radial = np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)
    assert np.allclose(radial, mo.upper_radius_mm)
    metres = arm_trajectories(15, 400, seed=0, scale=0.001)
    assert np.allclose(
        metres.table[["X", "Y", "Z"]].to_numpy(), st.table[["X", "Y", "Z"]].to_numpy() * 1e-3, equal_nan=True
    )


def test_injected_errors_have_labels_and_sizes():
    st = head_trajectories(15, 400, seed=1)
    inj = inject_errors(st, fraction=0.2, seed=2)
    assert set(inj.injections["kind"]) == set(ERROR_KINDS)
    pid = inj.table["point_id"].to_numpy()
    for _, row in inj.injections.iterrows():
        rows = np.flatnonzero((pid == row.point_id) & inj.tracked)
        lab = inj.label[rows]
        assert (lab[inj.table["frame"].to_numpy()[rows] >= row.onset_frame] == row.kind).all()
        if row.kind == "jump":  # the whole false part is off by about the jump distance
            f = rows[inj.false[rows]]
            assert (
                f.size
                and np.median(np.linalg.norm(inj.table.loc[f, ["X", "Y", "Z"]].to_numpy() - inj.truth[f], axis=1))
                > 0.5 * row.size_mm
            )
    # rows of clean trajectories are unchanged and correct
    clean = ~np.isin(pid, inj.injections["point_id"])
    assert np.allclose(inj.table.loc[clean, ["X", "Y", "Z"]], st.table.loc[clean, ["X", "Y", "Z"]], equal_nan=True)
    assert not inj.false[clean].any()
    sc = removal_scores(np.zeros(len(inj.table), bool), inj)
    assert sc.attrs["recall"] == 0 and sc.attrs["false_positive_rate"] == 0
    with pytest.raises(InputError, match="kinds must be"):
        inject_errors(st, kinds=("teleport",))
