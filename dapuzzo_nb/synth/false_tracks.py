"""Labelled tracking errors injected into correct synthetic trajectory sets, and the scores of a filter.

Error kinds (thesis 7.2.2: "false trajectories" and their "false parts"), sizes in units of the set's
object-space pixel footprint ``px_mm`` (what an image-space tracker gets wrong by):

- ``jump``: from an onset frame on the trajectory follows another material point ``jump_px`` away along the
  surface (a wrong correlation peak);
- ``slip``: from the onset the tracked material point slides along the surface at ``slip_px_per_frame``
  (the patch creeps in poor texture);
- ``frozen``: from the onset the point stays where it was on the previous frame (locked on a static
  texture: background, highlight), white noise only;
- ``erratic``: whole false trajectories: from their first frame a random walk of ``erratic_px`` per frame
  and axis around the material point (the tracker wanders in textureless regions).

Labels: ``label`` names the kind of every row of an injected trajectory from its onset; ``false`` marks the
rows that are wrong — from the first frame where the injected position (without the common tracking noise)
is more than 3 σ (σ = the row's 3-D position σ, √(σx² + σy² + σz²)) from the original material point's
truth, to the end of the trajectory. Rows before that are within the tracking noise of the truth and
count as correct.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T

from .trajectories import SyntheticTrajectories

__all__ = ["ERROR_KINDS", "inject_errors", "removal_scores", "recall_by_size"]

ERROR_KINDS = ("jump", "slip", "frozen", "erratic")


def inject_errors(
    st: SyntheticTrajectories,
    *,
    fraction: float = 0.1,
    kinds=ERROR_KINDS,
    seed: int = 0,
    jump_px=(3.0, 15.0),
    slip_px_per_frame=(0.3, 1.5),
    erratic_px=(1.0, 3.0),
    min_length: int = 6,
) -> SyntheticTrajectories:
    """A copy of ``st`` with errors injected into ``fraction`` of its trajectories of ≥ ``min_length`` frames.

    Kinds are assigned in turn; sizes drawn uniformly in the given ranges [px]. Partial errors start at a
    frame drawn uniformly from the third to the last frame of the trajectory; ``erratic`` ones at its first.
    """
    kinds = tuple(kinds)
    bad = [k for k in kinds if k not in ERROR_KINDS]
    if bad or not kinds:
        raise InputError(f"inject_errors: kinds must be some of {ERROR_KINDS}, got {kinds}")
    if not (0 < fraction <= 1):
        raise InputError(f"inject_errors: fraction must be in (0, 1], got {fraction}")
    rng = np.random.default_rng(seed)
    tab = st.table
    pid = tab["point_id"].to_numpy()
    frame = tab["frame"].to_numpy()
    tracked = st.tracked
    rows_of = pd.Series(np.arange(len(tab)))[tracked].groupby(pid[tracked]).agg(list)
    lengths = rows_of.map(len)
    eligible = lengths.index[lengths >= min_length].to_numpy()
    n_inj = int(round(fraction * len(eligible)))
    chosen = rng.choice(eligible, n_inj, replace=False) if n_inj else np.empty(0, int)
    clean = st.truth.copy()
    use_drift = np.ones(len(tab), bool)
    extra = np.zeros((len(tab), 3))
    label = np.array(st.label, dtype=object).copy()
    surf = st.surface
    px = st.px_mm
    records = []
    for i, p in enumerate(chosen):
        kind = kinds[i % len(kinds)]
        rows = np.asarray(rows_of[p])
        n = len(rows)
        on = 0 if kind == "erratic" else int(rng.integers(2, n))
        r = rows[on:]
        label[r] = kind
        m0 = st.material[r[:1]]
        phi = np.full(1, rng.uniform(0, 2 * math.pi))
        size = 0.0
        if kind == "jump":
            size = rng.uniform(*jump_px)
            m1 = surf.slide(m0, phi, np.full(1, size * px))
            for j, f in zip(r, frame[r]):
                clean[j] = surf.positions(m1, int(f))[0]
        elif kind == "slip":
            size = rng.uniform(*slip_px_per_frame)
            for k, (j, f) in enumerate(zip(r, frame[r])):
                m1 = surf.slide(m0, phi, np.full(1, size * px * (k + 1)))
                clean[j] = surf.positions(m1, int(f))[0]
        elif kind == "frozen":
            prev = rows[on - 1]
            clean[r] = st.truth[prev] + st.drift[prev]
            use_drift[r] = False
        else:  # erratic
            size = rng.uniform(*erratic_px)
            walk = np.cumsum(rng.standard_normal((len(r), 3)) * size * px, axis=0)
            extra[r] = walk - walk[0]
        records.append((int(p), kind, int(frame[r[0]]), float(size), float(size * px)))
    xyz = clean + st.white + np.where(use_drift[:, None], st.drift, 0.0) + extra
    # the systematic part of each row (without the white noise and the common drift) against the truth
    dev = np.linalg.norm(clean + extra - st.truth, axis=1)
    sig3 = 3.0 * np.linalg.norm(st.sigma, axis=1)
    false = np.zeros(len(tab), bool)
    for p in chosen:
        rows = np.asarray(rows_of[p])
        hit = np.flatnonzero(dev[rows] > sig3[rows])
        if hit.size:
            false[rows[hit[0] :]] = True
    new = tab.copy()
    new.loc[tracked, ["X", "Y", "Z"]] = xyz[tracked]
    inj = pd.DataFrame(records, columns=["point_id", "kind", "onset_frame", "size_px", "size_mm"])
    return replace(st, table=new, label=label, false=false, injections=inj)


def removal_scores(removed: np.ndarray, st: SyntheticTrajectories, *, min_frames: int = 3) -> pd.DataFrame:
    """Precision and recall of the removed tracked rows against the labels.

    removed: (n,) bool over the rows of ``st.table`` (True: the filter removed the row). Returns one row per
    error kind (rows of that kind that are false), "false (all kinds)", "correct" and the correct rows split
    by where they are ("input shorter than min frame": removed by design; "in injected trajectories": e.g. the
    frame before an onset, whose central velocity already holds the error; "in clean trajectories"): n, removed
    and the fraction removed. ``attrs``: precision (false among removed), recall, false_positive_rate.
    """
    removed = np.asarray(removed, bool)
    tr = st.tracked
    if removed.shape != tr.shape:
        raise InputError(f"removal_scores: removed must have {len(tr)} entries, got {removed.shape}")
    lab = np.asarray(st.label, dtype=object)
    false = st.false & tr
    correct = ~st.false & tr
    rows = []
    for kind in sorted({str(k) for k in lab[false]}):
        m = false & (lab == kind)
        rows.append({"rows": kind, "n": int(m.sum()), "removed": int((removed & m).sum())})
    rows.append({"rows": "false (all kinds)", "n": int(false.sum()), "removed": int((removed & false).sum())})
    rows.append({"rows": "correct", "n": int(correct.sum()), "removed": int((removed & correct).sum())})
    # where the removed correct rows are: trajectories already shorter than min frame in the input (removed
    # by design), injected trajectories (rows next to an error onset share its central difference), the rest
    pid = st.table["point_id"].to_numpy()
    seg = T.segment_ids(pid, st.table["frame"].to_numpy(), tr)
    length = np.bincount(seg[tr]) if tr.any() else np.zeros(0, int)
    short = tr & (length[np.maximum(seg, 0)] < min_frames)
    injected = np.isin(pid, pid[(lab != "") & tr])
    for name, m in (
        ("correct: input shorter than min frame", correct & short),
        ("correct: in injected trajectories", correct & ~short & injected),
        ("correct: in clean trajectories", correct & ~short & ~injected),
    ):
        rows.append({"rows": name, "n": int(m.sum()), "removed": int((removed & m).sum())})
    df = pd.DataFrame(rows).set_index("rows")
    df["fraction_removed"] = df["removed"] / df["n"].where(df["n"] > 0)
    n_rem = int((removed & tr).sum())
    df.attrs["precision"] = float((removed & false).sum() / n_rem) if n_rem else float("nan")
    df.attrs["recall"] = float(df.loc["false (all kinds)", "fraction_removed"])
    df.attrs["false_positive_rate"] = float(df.loc["correct", "fraction_removed"])
    return df


def recall_by_size(removed: np.ndarray, st: SyntheticTrajectories, bins_px=(0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)):
    """Recall of the false rows per injected kind and error size [px] bin (jump distance, slip per frame,
    random-walk step). Returns a DataFrame (kind, size_px bin, trajectories, false rows, removed, recall)."""
    removed = np.asarray(removed, bool)
    inj = st.injections
    if inj is None or len(inj) == 0:
        return pd.DataFrame(columns=["kind", "size_px", "trajectories", "false_rows", "removed", "recall"])
    pid = st.table["point_id"].to_numpy()
    false = st.false & st.tracked
    rows = []
    for (kind, b), grp in inj.groupby(
        [inj["kind"], pd.cut(inj["size_px"], list(bins_px), include_lowest=True)], observed=True
    ):
        m = false & np.isin(pid, grp["point_id"].to_numpy())
        n, k = int(m.sum()), int((m & removed).sum())
        rows.append(
            {
                "kind": kind,
                "size_px": str(b),
                "trajectories": len(grp),
                "false_rows": n,
                "removed": k,
                "recall": k / n if n else np.nan,
            }
        )
    return pd.DataFrame(rows)
