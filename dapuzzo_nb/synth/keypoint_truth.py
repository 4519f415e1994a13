"""Key-points with known truth on synthetic trajectory sets (what thesis 7.6 could not measure).

- :func:`marker_keypoints`: small cubes placed over tracked points at a frame — fictitious skin markers; the
  truth is the material point of the tracked point it was placed on, at every frame.
- :func:`joint_keypoints`: large cubes placed at the joints of an articulated surface (the arm's shoulder,
  elbow and wrist) — joint approximation; the truth is the joint trajectory.

Both return (:class:`~dapuzzo_nb.tracking.keypoints.KeyPointSet`, truth table ``keypoint, frame, X, Y, Z``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking.keypoints import KeyPoint, KeyPointSet

from .trajectories import SyntheticTrajectories

__all__ = ["point_spacing", "marker_keypoints", "joint_keypoints"]


def point_spacing(st: SyntheticTrajectories, frame: int) -> float:
    """Median nearest-neighbour distance of the tracked points at ``frame`` [table units]."""
    tab = st.table[st.tracked]
    p = tab.loc[tab["frame"] == frame, ["X", "Y", "Z"]].to_numpy()
    if len(p) < 2:
        raise InputError(f"point_spacing: fewer than 2 tracked points at frame {frame}")
    d, _ = cKDTree(p).query(p, k=2)
    return float(np.median(d[:, 1]))


def marker_keypoints(
    st: SyntheticTrajectories,
    n: int,
    frame: int,
    size: float,
    *,
    seed: int = 0,
    min_length: int = 10,
    table: pd.DataFrame | None = None,
) -> tuple[KeyPointSet, pd.DataFrame]:
    """``n`` small-cube key-points placed at the tracked positions of random points at ``frame`` (trajectories of
    ≥ min_length frames, correct rows only; as picking a tracked point in the editor), named m00, m01, …;
    truth: their material points over all frames. ``table``: pick only points tracked in it at ``frame`` (e.g.
    the filtered table the key-points will be tracked in)."""
    rng = np.random.default_rng(seed)
    tab = st.table
    ok = st.tracked & ~st.false & (tab["frame"].to_numpy() == frame)
    pid = tab["point_id"].to_numpy()
    lengths = pd.Series(pid[st.tracked]).value_counts()
    if table is not None:
        t = table[(table["frame"] == frame) & ((table["status"] == 0) if "status" in table.columns else True)]
        ok &= np.isin(pid, t["point_id"].to_numpy())
    cand = np.flatnonzero(ok & (lengths.reindex(pid).fillna(0).to_numpy() >= min_length))
    if cand.size < n:
        raise InputError(f"marker_keypoints: only {cand.size} long trajectories at frame {frame}, {n} asked")
    rows = rng.choice(cand, n, replace=False)
    kps, truth = [], []
    for i, r in enumerate(rows):
        name = f"m{i:02d}"
        xyz = tab.loc[tab.index[r], ["X", "Y", "Z"]].to_numpy(float)
        kps.append(KeyPoint(name, frame=frame, position=tuple(xyz), size=size))
        tr = st.material_truth(st.material[r], range(st.frames))
        truth.append(
            pd.DataFrame({"keypoint": name, "frame": np.arange(st.frames), "X": tr[:, 0], "Y": tr[:, 1], "Z": tr[:, 2]})
        )
    return KeyPointSet("markers", tuple(kps), units="mm"), pd.concat(truth, ignore_index=True)


def joint_keypoints(
    st: SyntheticTrajectories, frame: int, size: float, joints=None
) -> tuple[KeyPointSet, pd.DataFrame]:
    """Large-cube key-points at the true joint positions at ``frame``; truth: the joint trajectories."""
    jt = st.joints()
    if jt.empty:
        raise InputError(f"joint_keypoints: the surface of {st.name!r} has no joints")
    names = list(joints) if joints is not None else list(dict.fromkeys(jt["joint"]))
    kps = []
    for j in names:
        p = jt[(jt["joint"] == j) & (jt["frame"] == frame)][["X", "Y", "Z"]].to_numpy()
        if len(p) == 0:
            raise InputError(f"joint_keypoints: no joint {j!r} at frame {frame}")
        kps.append(KeyPoint(j, frame=frame, position=tuple(p[0]), size=size))
    connections = tuple((a, b) for a, b in zip(names[:-1], names[1:]))
    truth = jt[jt["joint"].isin(names)].rename(columns={"joint": "keypoint"}).reset_index(drop=True)
    return KeyPointSet("joints", tuple(kps), connections=connections, units="mm"), truth
