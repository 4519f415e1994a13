"""Key-points (thesis 7.3, fig. 7.16): exact tracking in a rigid field, stopping, backward tracking,
re-definition, JSON sets and templates, and accuracy against material-point and joint truth."""

import json

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.false_tracks import inject_errors
from dapuzzo_nb.synth.keypoint_truth import joint_keypoints, marker_keypoints, point_spacing
from dapuzzo_nb.synth.trajectories import arm_trajectories, head_trajectories
from dapuzzo_nb.tracking.filters import filter_trajectories
from dapuzzo_nb.tracking.keypoints import (
    TEMPLATE_NAMES,
    KeyPoint,
    KeyPointSet,
    keypoint_accuracy,
    template,
    track_keypoints,
)

STEP = np.array([2.0, -1.0, 0.5])


def _translating_cloud(frames=10, n=400, seed=0, x_limit=None):
    """Random points translating by STEP per frame; with x_limit the points beyond it are not tracked."""
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(0, 40, (n, 3))
    rows = []
    for i, p in enumerate(p0):
        for f in range(frames):
            q = p + f * STEP
            if x_limit is None or p[0] < x_limit:
                rows.append((i, f, *q))
    return pd.DataFrame(rows, columns=["point_id", "frame", "X", "Y", "Z"]), p0


def test_keypoint_follows_a_rigid_field_exactly_forward_and_backward():
    tab, p0 = _translating_cloud()
    start = np.array([20.0, 20.0, 20.0])
    ks = KeyPointSet("t", (KeyPoint("a", frame=4, position=tuple(start + 4 * STEP), size=10.0),))
    kp = track_keypoints(tab, ks, frame_rate_hz=25)
    assert (kp["status"] == S.OK).all() and len(kp) == 10
    assert np.allclose(kp[["X", "Y", "Z"]].to_numpy(), start + np.outer(np.arange(10), STEP), atol=1e-9)
    assert np.allclose(kp[["VX", "VY", "VZ"]].to_numpy(), STEP) and np.allclose(kp["VX_mm_s"], 50.0)
    assert (kp["n_inside"] > 0).all()


def test_keypoint_stops_when_the_cube_is_empty_and_can_be_defined_again():
    # points exist only at frames 0..5; a second definition at frame 7 of another field
    tab, _ = _translating_cloud(frames=6)
    tab2, _ = _translating_cloud(frames=10, seed=1)
    tab2 = tab2[tab2.frame >= 7].assign(point_id=lambda d: d.point_id + 10_000)
    both = pd.concat([tab, tab2], ignore_index=True)
    ks = KeyPointSet(
        "t",
        (
            KeyPoint("a", frame=0, position=(20.0, 20.0, 20.0), size=10.0),
            KeyPoint("a", frame=8, position=tuple(np.array([20.0, 20.0, 20.0]) + 8 * STEP), size=10.0),
        ),
    )
    kp = track_keypoints(both, ks).set_index("frame")
    assert (kp.loc[0:5, "status"] == S.OK).all() and (kp.loc[0:5, "definition"] == 0).all()
    assert kp.loc[6, "status"] == S.KEYPOINT_EMPTY and np.isnan(kp.loc[6, "X"])
    assert (kp.loc[7:9, "status"] == S.OK).all() and (kp.loc[7:9, "definition"] == 1).all()
    assert np.allclose(kp.loc[9, ["X", "Y", "Z"]].to_numpy(float), np.array([20.0, 20.0, 20.0]) + 9 * STEP)
    # never reached: not defined
    only = KeyPointSet("t", (KeyPoint("b", frame=2, position=(20.0, 20.0, 20.0), size=10.0),))
    kp2 = track_keypoints(both, only).set_index("frame")
    assert kp2.loc[6, "status"] == S.KEYPOINT_EMPTY and kp2.loc[8, "status"] == S.KEYPOINT_NOT_DEFINED


def test_outside_every_trajectory_and_unplaced_sets_are_clear_errors():
    tab, _ = _translating_cloud(frames=4)
    far = KeyPointSet("t", (KeyPoint("far", frame=1, position=(1e4, 0, 0), size=5.0),))
    with pytest.raises(InputError, match="outside every trajectory"):
        track_keypoints(tab, far)
    with pytest.raises(InputError, match="no key-point is placed"):
        track_keypoints(tab, template("walking"))
    with pytest.raises(InputError, match="no cube size"):
        track_keypoints(tab, KeyPointSet("t", (KeyPoint("a", frame=1, position=(20, 20, 20)),)))
    with pytest.raises(InputError, match="size must be > 0"):
        KeyPoint("a", size=0)
    with pytest.raises(InputError, match="unknown key-point"):
        KeyPointSet("t", (KeyPoint("a"),), connections=(("a", "b"),))


def test_sets_round_trip_json_and_the_thesis_templates(tmp_path):
    w, b = template("walking"), template("baseball")
    assert TEMPLATE_NAMES == ("walking", "baseball")
    assert len(w.names) == 15 and {"left_foot", "right_knee", "neck", "head", "bust"} <= set(w.names)
    assert len(b.names) == 18 and {"nose", "left_eye", "neck_left", "trunk_centre", "head_top"} <= set(b.names)
    assert not any(k.placed for k in w.keypoints)
    placed = w.with_keypoint(KeyPoint("head", frame=3, position=(1, 2, 3), size=40.0)).with_connection("head", "bust")
    assert placed.names == w.names and len(placed.placed().keypoints) == 1
    p = placed.save(tmp_path / "walk.json")
    back = KeyPointSet.load(p)
    assert back == placed
    d = json.loads(p.read_text())
    d["keypoints"][0]["colour"] = "red"
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="unknown field"):
        KeyPointSet.load(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(InputError, match="not valid JSON"):
        KeyPointSet.load(tmp_path / "broken.json")


def test_accuracy_of_small_and_large_cubes_against_truth():
    # markers on the skin (small cubes) on the head and the arm, joints (large cubes) on the arm, after filtering
    head = head_trajectories(16, 900, seed=4)
    f0 = 8
    hf = filter_trajectories(inject_errors(head, seed=5).table).filtered()
    h = point_spacing(head, f0)
    ks, truth = marker_keypoints(head, 12, f0, 4 * h, seed=1, table=hf)
    _, acc = keypoint_accuracy(track_keypoints(hf, ks), truth)
    sigma = float(np.median(np.linalg.norm(head.sigma, axis=1)))  # 3-D position noise
    assert acc["frames"].min() >= 12 and acc["mean"].mean() < 2 * sigma and acc["max"].median() < 4 * sigma
    # a marker on a non-rigid part (the mouth) drifts with the mean motion of its cube even on clean data;
    # after injecting errors and filtering, no marker is worse than it is on the clean, unfiltered set
    _, clean = keypoint_accuracy(track_keypoints(head.table, ks), truth)
    assert (acc["max"].to_numpy() < clean["max"].to_numpy() + 2 * sigma).all()
    arm = arm_trajectories(24, 900, seed=4)
    af = filter_trajectories(inject_errors(arm, seed=5).table).filtered()
    ks, truth = marker_keypoints(arm, 12, 12, 4 * point_spacing(arm, 12), seed=1, table=af)
    _, acc = keypoint_accuracy(track_keypoints(af, ks), truth)
    sigma = float(np.median(np.linalg.norm(arm.sigma, axis=1)))
    assert acc["mean"].mean() < 3 * sigma
    kj, tj = joint_keypoints(arm, 12, 120.0)
    _, accj = keypoint_accuracy(track_keypoints(af, kj), tj)
    assert (accj["frames"] == 24).all()
    # a joint approximation: within the limb's radius (36-45 mm) on average, not a measurement
    assert accj["mean"].max() < 30.0 and accj["mean"].min() > 2 * sigma
