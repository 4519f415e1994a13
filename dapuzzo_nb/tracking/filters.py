"""Trajectory filters of thesis 7.2.2 / 7.5.4: the velocity and acceleration filter and the uniformity filter.

Both work on the trajectory table (:mod:`dapuzzo_nb.tracking.table`); a *trajectory* is the rows of one
``point_id`` tracked at consecutive frames (a gap or a non-tracked row ends it). Velocities and
accelerations are those of :mod:`dapuzzo_nb.tracking.kinematics` (central differences, one-sided velocity at
the ends), in table length units per frame.

Velocity and acceleration filter (7.2.2.1, 7.5.4.1, fig. 7.10 left)
    *min frame*: trajectories shorter than this are removed (default 3, the thesis's advice);
    *max velocity*, *max acceleration*: a trajectory is truncated at the first frame where |v| or |a|
    exceeds the threshold — that row and all later rows of the trajectory are removed.

Uniformity filter, ``method="grid"``: the thesis (7.2.2.2, 7.5.4.2, fig. 7.11–7.12), frame by frame in
time order: the object space is cut into cubic voxels of edge *voxel size* on a fixed grid (origin: the
minimum of all tracked positions); for every voxel holding at least *min density* trajectories at the
frame the local mean velocity vector m of those trajectories is computed; each trajectory in the voxel whose
actual velocity |v| ≥ *min velocity* (a stationary one is not checked) is compared with m: the magnitude
difference 100 · | |v| − |m| | / |m| [%] and the angle between v and m [deg]. Where one of them exceeds
*max difference magnitude* / *max angle* the trajectory is truncated at that frame; a truncated trajectory
no longer contributes to the means of later frames. Cases the thesis leaves open, decided here: only inner
frames (central velocities) are averaged and checked (a one-sided end velocity is the velocity half a frame
away, off by half the acceleration); where |m| < min velocity (a stationary voxel) the magnitude
difference is taken relative to min velocity and the angle is not checked (a stationary mean has no
direction).

Uniformity filter, ``method="neighbours"`` (the default): a variant with its own name, built because the fixed grid
both leaves the points of sparse border voxels unchecked and compares the others with a mean that a velocity
gradient, a grid border or one wrong vector moves (docs/trajectory_filters.md gives the measured difference). Per
frame, the local velocity m of a trajectory is the component-wise median of the velocities of its *min density*
nearest other trajectories within *voxel size* (*velocity model* "linear": a robust linear model of them in the
tangent plane, evaluated at the trajectory, :func:`~dapuzzo_nb.tracking.local_motion.local_reference`); a
trajectory is checked when it or its neighbourhood moves (max(|v|, |m|) ≥ *min velocity*: a point frozen among
moving neighbours is checked) and truncated where v − m is significant: its squared Mahalanobis distance in the
metric of the velocity covariance (× *noise scale*², plus the neighbours' spread that the noise does not explain)
beyond the χ²(3) quantile 1 − *significance* (:func:`noise_test`) — and, where they are given, also beyond *max
difference magnitude* or *max angle*. Not cut: a trajectory that moves like *support* of its neighbours. The cut
goes on the next frame where the step into the flagged frame agrees with the neighbours'. A window test over *drift
window* frames (limit *drift factor* × the χ² limit) finds slow slips and cuts them where they began (the first
frame from which the displacement since the window's start departs beyond the χ²(3) 95 % quantile); the cut
placement and the window test always use the linear model (docs/trajectory_filters.md).

After both filters the remaining parts shorter than *min frame* are removed as well. Every removed tracked
row gets a status code (:mod:`dapuzzo_nb.status` 80–86) and every cut is recorded: trajectory, point,
frame, reason, the value and the threshold (:attr:`FilterResult.cuts`).

Thresholds not given are derived from the data (:mod:`dapuzzo_nb.tracking.filter_thresholds`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError

from . import filter_thresholds as FT
from . import table as T
from .kinematics import KIND_CENTRAL
from .local_motion import (
    frame_deviation,
    kinematics_of,
    noise_test,
    position_covariance,
    relative_deviation,
    support_count,
    velocity_covariance,
    voxel_keys,
    window_deviation,
)

__all__ = [
    "VelocityFilterOptions",
    "UniformityFilterOptions",
    "FilterResult",
    "filter_trajectories",
    "velocity_acceleration_filter",
    "uniformity_filter",
    "table_7_3",
    "prepare",
]

#: "neighbours" (default; a variant, see the module docstring) and "grid" (the thesis's flowchart, fig. 7.12)
UNIFORMITY_METHODS = ("neighbours", "grid")

#: "neighbours" parameters with documented defaults, never derived from the data
NOT_DERIVED = ("drift_window", "drift_factor", "support", "velocity_model")
#: the local velocity of the neighbours variant's per-frame noise test
VELOCITY_MODELS = ("median", "linear")

CUT_COLUMNS = ["trajectory", "point_id", "frame", "detected_frame", "status", "reason", "value", "threshold", "filter"]


def _positive(name, v, *, allow_none=True, integer=False):
    if v is None:
        if allow_none:
            return None
        raise InputError(f"{name} is required")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or f <= 0:
        raise InputError(f"{name} must be > 0, got {v!r}")
    if integer:
        if f != int(f):
            raise InputError(f"{name} must be an integer, got {v!r}")
        return int(f)
    return f


@dataclass(frozen=True)
class VelocityFilterOptions:
    """Velocity and acceleration filter (thesis 7.5.4.1); None: derived from the data.

    min_frames: minimal trajectory length [frames] (default 3). max_velocity [length/frame],
    max_acceleration [length/frame²]: truncation thresholds.
    """

    min_frames: int = 3
    max_velocity: float | None = None
    max_acceleration: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "min_frames", _positive("min_frames", self.min_frames, allow_none=False, integer=True))
        object.__setattr__(self, "max_velocity", _positive("max_velocity", self.max_velocity))
        object.__setattr__(self, "max_acceleration", _positive("max_acceleration", self.max_acceleration))


@dataclass(frozen=True)
class UniformityFilterOptions:
    """Uniformity filter (thesis 7.5.4.2); None: derived from the data.

    voxel_size [length]; min_density [trajectories per voxel]; min_velocity [length/frame];
    max_difference_pct [%]; max_angle_deg [deg] (≥ 180 never truncates by angle); method: "grid" (the
    thesis's flowchart) or "neighbours" (the variant, see :data:`UNIFORMITY_METHODS`). For "neighbours" only:
    noise_scale (factor on the velocity σ, derived: calibrated on the data), significance (false-alarm
    probability of the noise test per trajectory-frame, derived: 1 % per average trajectory), and, never
    derived: drift_window (frames of the window test for slow slips, 0 = off; 8), drift_factor (its limit in
    units of the noise test's; 2), support (a trajectory moving like this many of its neighbours is not cut,
    0 = off; 2) and velocity_model (the local velocity of the per-frame noise test: "median" of the neighbours,
    the default, or "linear": the robust linear model of :func:`~.local_motion.local_reference`, which the cut
    placement and the window test always use; docs/trajectory_filters.md gives both's figures).
    """

    voxel_size: float | None = None
    min_density: int | None = None
    min_velocity: float | None = None
    max_difference_pct: float | None = None
    max_angle_deg: float | None = None
    method: str = "neighbours"
    noise_scale: float | None = None
    significance: float | None = None
    drift_window: int = 8
    drift_factor: float = 2.0
    support: int = 2
    velocity_model: str = "median"

    def __post_init__(self):
        if self.velocity_model not in VELOCITY_MODELS:
            raise InputError(f"velocity_model must be one of {', '.join(VELOCITY_MODELS)}, got {self.velocity_model!r}")
        if self.drift_window is None or self.drift_window == 0:
            object.__setattr__(self, "drift_window", 0)
        else:
            object.__setattr__(self, "drift_window", _positive("drift_window", self.drift_window, integer=True))
        object.__setattr__(self, "drift_factor", _positive("drift_factor", self.drift_factor, allow_none=False))
        if self.support is None or self.support == 0:
            object.__setattr__(self, "support", 0)
        else:
            object.__setattr__(self, "support", _positive("support", self.support, integer=True))
        object.__setattr__(self, "noise_scale", _positive("noise_scale", self.noise_scale))
        object.__setattr__(self, "significance", _positive("significance", self.significance))
        if self.significance is not None and self.significance >= 1:
            raise InputError(f"significance must be in (0, 1), got {self.significance}")
        if self.method not in UNIFORMITY_METHODS:
            raise InputError(f"uniformity method must be one of {', '.join(UNIFORMITY_METHODS)}, got {self.method!r}")
        object.__setattr__(self, "voxel_size", _positive("voxel_size", self.voxel_size))
        object.__setattr__(self, "min_density", _positive("min_density", self.min_density, integer=True))
        object.__setattr__(self, "min_velocity", _positive("min_velocity", self.min_velocity))
        object.__setattr__(self, "max_difference_pct", _positive("max_difference_pct", self.max_difference_pct))
        object.__setattr__(self, "max_angle_deg", _positive("max_angle_deg", self.max_angle_deg))

    @property
    def complete(self) -> bool:
        return all(v is not None for v in asdict(self).values())

    def thresholds(self) -> dict:
        """The numeric parameters (None where not given; the noise test's only for "neighbours")."""
        d = {k: v for k, v in asdict(self).items() if k != "method"}
        if self.method == "grid":
            for key in ("noise_scale", "significance", *NOT_DERIVED):
                d.pop(key)
        return d


@dataclass
class FilterResult:
    """Outcome of the filters over the rows of ``table`` (validated, sorted by point_id and frame).

    removed: (n,) bool, tracked rows the filters removed. row_status: (n,) status per row: 0 kept, 80–86
    removed by a filter, the original code on rows that were not tracked. cuts: one row per cut
    (:data:`CUT_COLUMNS`: ``frame`` is where the trajectory is cut, ``detected_frame`` where the test fired — later
    for a slip the window test dated back to its onset —, ``value`` and ``threshold`` the test's there).
    thresholds: the values used ({"velocity": {...}, "uniformity": {...}}) and
    suggestions: the derived ones with the statistics they come from.
    """

    table: pd.DataFrame
    removed: np.ndarray
    row_status: np.ndarray
    cuts: pd.DataFrame
    thresholds: dict = field(default_factory=dict)
    suggestions: dict = field(default_factory=dict)

    @property
    def kept(self) -> np.ndarray:
        tracked = self.row_status == S.OK
        return tracked & ~self.removed

    def filtered(self) -> pd.DataFrame:
        """The table without the removed rows (same columns).

        With a ``status`` column, a cut trajectory ends as the schema asks: its first removed row stays, with
        NaN positions and the filter's status, when rows of the trajectory are kept before it; its other
        removed rows and the trajectory's old end row (the non-tracked row after it) are dropped.
        """
        tab = self.table
        keep = ~self.removed
        if T.STATUS not in tab.columns:
            return tab[keep].reset_index(drop=True)
        status = tab[T.STATUS].to_numpy()
        pid = tab["point_id"].to_numpy()
        seg = T.segment_ids(pid, tab["frame"].to_numpy(), status == 0)
        rows = np.flatnonzero(seg >= 0)
        s = seg[rows]
        last = rows[np.r_[s[1:] != s[:-1], True]]  # last row of each segment, in segment order
        cut = np.unique(seg[self.removed])
        out = tab.copy()
        if cut.size:
            rem = np.flatnonzero(self.removed)
            rs = seg[rem]
            first_rem = rem[np.r_[True, rs[1:] != rs[:-1]]]  # first removed row per cut segment
            prev = first_rem - 1
            ends = first_rem[(prev >= 0) & (seg[np.maximum(prev, 0)] == seg[first_rem]) & keep[np.maximum(prev, 0)]]
            keep[ends] = True
            out.loc[ends, list(T.XYZ)] = np.nan
            out.loc[ends, T.STATUS] = self.row_status[ends]
            old_end = last[cut] + 1
            old_end = old_end[old_end < len(tab)]
            old_end = old_end[(status[old_end] != 0) & (pid[old_end] == pid[old_end - 1])]
            keep[old_end] = False
        return out[keep].reset_index(drop=True)

    def summary(self) -> dict:
        """Counts of removed rows per reason and of trajectories before/after (JSON-ready)."""
        st = self.row_status[self.removed]
        return {
            "rows_tracked": int(self.kept.sum() + self.removed.sum()),
            "rows_kept": int(self.kept.sum()),
            "rows_removed": int(self.removed.sum()),
            "removed_by": S.status_counts(st) if st.size else {},
            "cuts": int(len(self.cuts)),
            **table_7_3(self.table, self.filtered(), name="").iloc[0].drop(["sequence"]).to_dict(),
        }


def prepare(table: pd.DataFrame, name: str = "trajectories") -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """Validate and sort; returns (table, tracked mask, segment numbers)."""
    tab = T.validate_table(table, name=name)
    tracked = tab[T.STATUS].to_numpy() == 0 if T.STATUS in tab.columns else np.ones(len(tab), bool)
    if not tracked.any():
        raise InputError(f"{name}: no tracked rows (status 0)")
    seg = T.segment_ids(tab["point_id"].to_numpy(), tab["frame"].to_numpy(), tracked)
    return tab, tracked, seg


def _cut_segments(alive: np.ndarray, seg: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Index of the first ``bad`` row of every segment (-1: none), over rows where ``alive``."""
    n_seg = int(seg.max()) + 1 if seg.size else 0
    first = np.full(n_seg, -1, np.int64)
    idx = np.flatnonzero(bad & alive)
    if idx.size:
        s = seg[idx]
        order = np.lexsort((idx, s))
        s, idx = s[order], idx[order]
        take = np.r_[True, s[1:] != s[:-1]]
        first[s[take]] = idx[take]
    return first


def _remove_from(alive, seg, first_bad, codes, row_status):
    """Remove, per segment, the rows from its first bad row on; writes ``codes`` into row_status."""
    has = first_bad[np.maximum(seg, 0)] >= 0
    cut_at = first_bad[np.maximum(seg, 0)]
    rows = alive & (seg >= 0) & has & (np.arange(len(seg)) >= cut_at)
    row_status[rows] = codes[cut_at[rows]]
    alive &= ~rows
    return rows


def _min_frames(alive, seg, min_frames, row_status, tab, cuts, filt):
    """Remove the alive parts of segments shorter than ``min_frames``."""
    n = np.bincount(seg[alive & (seg >= 0)], minlength=int(seg.max()) + 1)
    short = alive & (seg >= 0) & (n[np.maximum(seg, 0)] < min_frames)
    if short.any():
        row_status[short] = S.FILTER_MIN_FRAMES
        alive &= ~short
        idx = np.flatnonzero(short)
        first = idx[np.r_[True, seg[idx][1:] != seg[idx][:-1]]]
        cuts.append(
            pd.DataFrame(
                {
                    "trajectory": seg[first],
                    "point_id": tab["point_id"].to_numpy()[first],
                    "frame": tab["frame"].to_numpy()[first],
                    "detected_frame": tab["frame"].to_numpy()[first],
                    "status": S.FILTER_MIN_FRAMES,
                    "reason": S.status_name(S.FILTER_MIN_FRAMES),
                    "value": n[seg[first]].astype(float),
                    "threshold": float(min_frames),
                    "filter": filt,
                }
            )
        )


def velocity_acceleration_filter(
    tab: pd.DataFrame, alive: np.ndarray, seg: np.ndarray, opts: VelocityFilterOptions, row_status, cuts: list
) -> None:
    """Truncate at the first |v| > max_velocity or |a| > max_acceleration (in place on alive/row_status)."""
    k = kinematics_of(tab, alive, seg)
    speed = np.linalg.norm(k["v"], axis=1)
    acc = np.linalg.norm(k["a"], axis=1)
    with np.errstate(invalid="ignore"):
        over_v = (speed > opts.max_velocity) & alive
        over_a = (acc > opts.max_acceleration) & alive
    first = _cut_segments(alive, seg, over_v | over_a)
    codes = np.where(over_v, S.FILTER_VELOCITY, S.FILTER_ACCELERATION)
    at = first[first >= 0]
    if at.size:
        cuts.append(
            pd.DataFrame(
                {
                    "trajectory": seg[at],
                    "point_id": tab["point_id"].to_numpy()[at],
                    "frame": tab["frame"].to_numpy()[at],
                    "detected_frame": tab["frame"].to_numpy()[at],
                    "status": codes[at],
                    "reason": [S.status_name(c) for c in codes[at]],
                    "value": np.where(over_v[at], speed[at], acc[at]),
                    "threshold": np.where(over_v[at], opts.max_velocity, opts.max_acceleration),
                    "filter": "velocity",
                }
            )
        )
    _remove_from(alive, seg, first, codes, row_status)


def uniformity_filter(
    tab: pd.DataFrame, alive: np.ndarray, seg: np.ndarray, opts: UniformityFilterOptions, row_status, cuts: list
) -> None:
    """The flowchart of fig. 7.12, frame by frame (in place on alive/row_status); see the module docstring.

    Only inner rows (central-difference velocities) are averaged and checked: the one-sided velocity at a
    trajectory end is the velocity half a frame away, off by half the acceleration.
    """
    xyz = tab[list(T.XYZ)].to_numpy(float)
    frame = tab["frame"].to_numpy()
    k = kinematics_of(tab, alive, seg)
    v = k["v"]
    if opts.method == "neighbours":
        cov_pos = position_covariance(tab)
        cov_v = velocity_covariance(tab, alive, seg)
    origin = xyz[alive].min(axis=0)
    keys = voxel_keys(np.where(alive[:, None], xyz, origin), origin, opts.voxel_size)
    has_v = alive & (k["kind"] == KIND_CENTRAL)
    order = np.flatnonzero(has_v)[np.argsort(frame[has_v], kind="stable")]
    fr_sorted = frame[order]
    bounds = np.flatnonzero(np.r_[True, fr_sorted[1:] != fr_sorted[:-1], True])
    n_seg = int(seg.max()) + 1
    cut_frame = np.full(n_seg, np.iinfo(np.int64).max)
    cut_rows, cut_codes, cut_vals, cut_thr, cut_det = [], [], [], [], []
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        idx = order[b0:b1]
        t = fr_sorted[b0]
        idx = idx[cut_frame[seg[idx]] > t]
        if idx.size <= opts.min_density:
            continue
        pct, ang, _, _, m, spread2, ref_var, *nb = frame_deviation(
            opts.method,
            xyz[idx],
            v[idx],
            keys[idx],
            opts.voxel_size,
            opts.min_density,
            opts.min_velocity,
            linear=opts.velocity_model == "linear",
            return_neighbours=opts.method == "neighbours",
        )
        shift = np.zeros(len(idx), np.int64)  # where the cut goes: the row (0) or the next one (1)
        maxd, maxa = opts.max_difference_pct, opts.max_angle_deg
        with np.errstate(invalid="ignore"):
            bad_m = (pct > maxd) if maxd is not None else np.zeros(len(idx), bool)
            bad_a = (ang > maxa) if maxa is not None else np.zeros(len(idx), bool)
        value = np.where(bad_m, pct, ang)
        limit = np.where(bad_m, maxd or np.nan, maxa or np.nan)
        code = np.where(bad_m, S.FILTER_UNIFORMITY_MAGNITUDE, S.FILTER_UNIFORMITY_ANGLE)
        if opts.method == "grid":
            bad = bad_m | bad_a
        else:
            relative = maxd is not None or maxa is not None
            d2, lim = noise_test(
                v[idx],
                np.nan_to_num(m),
                cov_v[idx],
                spread2,
                np.nan_to_num(ref_var),
                opts.noise_scale,
                opts.significance,
            )
            sig = np.isfinite(pct) & (d2 > lim)
            if opts.support and sig.any():
                # a trajectory that moves like `support` of its neighbours is not an isolated wrong one
                rows = np.flatnonzero(sig)
                sup = support_count(v[idx], cov_v[idx], nb[0], opts.noise_scale**2, SUPPORT_LIMIT, rows=rows)
                sig[rows[sup >= opts.support]] = False
            bad = sig & (bad_m | bad_a) if relative else sig
            if not relative:
                value, limit = d2, np.full(len(idx), lim)
                code = np.full(len(idx), S.FILTER_UNIFORMITY_NEIGHBOURS)
                shift = _localise(bad, idx, xyz, cov_pos, seg, nb[0], opts.min_density)
                if opts.drift_window:
                    d2w, cand, s2w = _drift_deviation(
                        idx, opts.drift_window, xyz, cov_pos, seg, opts.voxel_size, opts.min_density, opts.support
                    )
                    with np.errstate(invalid="ignore"):
                        sw = (d2w > opts.drift_factor * lim) & ~bad
                    if sw.any():
                        on = _drift_onset(sw, idx, opts.drift_window, xyz, cov_pos, seg, cand, opts.min_density, s2w)
                        shift = np.where(sw, on, shift)
                    bad |= sw
                    value = np.where(sw, d2w, value)
                    limit = np.where(sw, opts.drift_factor * lim, limit)
                    code = np.where(sw, S.FILTER_UNIFORMITY_DRIFT, code)
        if bad.any():
            r = idx[bad] + shift[bad]
            cut_frame[seg[r]] = frame[r]
            cut_rows.append(r)
            cut_codes.append(code[bad])
            cut_vals.append(value[bad])
            cut_thr.append(limit[bad])
            cut_det.append(np.full(int(bad.sum()), t))
    if not cut_rows:
        return
    r = np.concatenate(cut_rows)
    code = np.concatenate(cut_codes)
    first = np.full(n_seg, -1, np.int64)
    first[seg[r]] = r
    codes = np.zeros(len(tab), np.int64)
    codes[r] = code
    cuts.append(
        pd.DataFrame(
            {
                "trajectory": seg[r],
                "point_id": tab["point_id"].to_numpy()[r],
                "frame": frame[r],
                "detected_frame": np.concatenate(cut_det),
                "status": code,
                "reason": [S.status_name(c) for c in code],
                "value": np.concatenate(cut_vals),
                "threshold": np.concatenate(cut_thr),
                "filter": "uniformity",
            }
        )
    )
    _remove_from(alive, seg, first, codes, row_status)


#: χ²(3) 95 % quantile: the step before a flagged central velocity "agrees with its neighbours" below it
LOCALISE_LIMIT = 7.814727903251178
#: χ²(3) 99 % quantile: two velocities "move alike" below it (the support test)
SUPPORT_LIMIT = 11.344866730144373


def _displacements(idx, span, xyz, seg):
    """x(t) − x(t − span) of the rows ``idx`` (NaN where the trajectory is younger) and the rows t − span."""
    back = idx - span
    ok = back >= 0
    ok[ok] = seg[back[ok]] == seg[idx[ok]]
    d = np.full((len(idx), 3), np.nan)
    d[ok] = xyz[idx[ok]] - xyz[back[ok]]
    return d, np.where(ok, back, idx)


def _localise(bad, idx, xyz, cov_pos, seg, nb, k):
    """Per flagged row: 1 where the cut belongs on the next row. The central velocity at t spans t − 1 … t + 1;
    where the step t − 1 → t agrees with the neighbours' steps (below the χ²(3) 95 % quantile) the error lies in
    the step t → t + 1 and row t is kept."""
    shift = np.zeros(len(idx), np.int64)
    if bad.any():
        d, back = _displacements(idx, 1, xyz, seg)
        d2b, _ = relative_deviation(xyz[idx], d, cov_pos[idx] + cov_pos[back], nb, k)
        with np.errstate(invalid="ignore"):
            shift[bad & (d2b < LOCALISE_LIMIT)] = 1
    return shift


def _drift_deviation(idx, window, xyz, cov_pos, seg, reach, k, support):
    """The window test of the "neighbours" variant: the displacement over ``window`` frames against that of
    the k of the 2k nearest trajectories whose distance changed least (:func:`window_deviation`); NaN (not
    flagged) where ``support`` of those 2k moved alike over the window."""
    from scipy.spatial import cKDTree

    n = len(idx)
    kc = min(2 * k, n - 1)
    if kc < k:
        return np.full(n, np.nan), np.full((n, 0), n), float("nan")
    dist, cand = cKDTree(xyz[idx]).query(xyz[idx], k=kc + 1, distance_upper_bound=reach)
    cand = np.where(np.isfinite(dist), cand, n)[:, 1:]
    d, back = _displacements(idx, window, xyz, seg)
    cov_d = cov_pos[idx] + cov_pos[back]
    xb = np.where(np.isfinite(d), xyz[back], np.nan)
    d2, s2 = window_deviation(xyz[idx], xb, cov_d, cand, k)
    if support and np.isfinite(s2):
        with np.errstate(invalid="ignore"):
            flagged = np.flatnonzero(d2 > LOCALISE_LIMIT)  # only where the test can matter
        sup = support_count(d, cov_d, cand, s2, SUPPORT_LIMIT, rows=flagged)
        d2[flagged[sup >= support]] = np.nan
    return d2, cand, s2


def _drift_onset(flag, idx, window, xyz, cov_pos, seg, cand, k, scale2):
    """Per row flagged by the window test: the row offset (≤ 0) of the slip's onset, where the cut goes.

    A slip accumulates: x(t − W + s) − x(t − W) departs from the neighbours' displacement more with every s. The
    same test (:func:`window_deviation`, with the noise scale ``scale2`` calibrated over the whole window: the
    sub-spans' noise is no larger) over s = W − 1 … 1 dates the onset to the first s from which every longer
    sub-span departs beyond the χ²(3) 95 % quantile; the rows from there on hold the error. Without it the cut
    lands where the whole window's deviation first passes its limit, frames after the onset. Only the flagged
    rows and their candidate neighbours are evaluated."""
    shift = np.zeros(len(idx), np.int64)
    d, back = _displacements(idx, window, xyz, seg)
    rows = np.flatnonzero(flag & np.isfinite(d).all(axis=1))
    if rows.size == 0 or not np.isfinite(scale2):
        return shift
    n = len(idx)
    sub = np.unique(np.concatenate([rows, cand[rows][cand[rows] < n]]))
    remap = np.full(n + 1, len(sub))
    remap[sub] = np.arange(len(sub))
    at = remap[rows]  # the flagged rows within sub
    c_sub = np.full((len(sub), cand.shape[1]), len(sub))
    c_sub[at] = remap[np.minimum(cand[rows], n)]
    i_sub, b_sub = idx[sub], back[sub]
    ok = np.isfinite(d[sub]).all(axis=1)
    xb = np.where(ok[:, None], xyz[b_sub], np.nan)
    onset = np.full(rows.size, window, np.int64)  # the sub-span from which the departure holds (W: the row itself)
    holding = np.ones(rows.size, bool)
    for s in range(window - 1, 0, -1):
        now = np.where(ok, i_sub - (window - s), i_sub)
        xs = np.where(ok[:, None], xyz[now], np.nan)
        d2, _ = window_deviation(xs, xb, cov_pos[now] + cov_pos[b_sub], c_sub, k, scale2)
        with np.errstate(invalid="ignore"):
            holding &= d2[at] > LOCALISE_LIMIT
        onset[holding] = s
        if not holding.any():
            break
    shift[rows] = onset - window
    return shift


def filter_trajectories(
    table: pd.DataFrame,
    velocity: VelocityFilterOptions | None = VelocityFilterOptions(),
    uniformity: UniformityFilterOptions | None = UniformityFilterOptions(),
    *,
    name: str = "trajectories",
) -> FilterResult:
    """Run the velocity/acceleration filter, then the uniformity filter (either may be None: skipped).

    Thresholds left None are derived from the data the filter sees (:mod:`.filter_thresholds`): the velocity
    filter's from the table after *min frame*, the uniformity filter's from the table the velocity filter
    leaves. ``result.filtered()`` is the table without the removed rows.
    """
    if velocity is None and uniformity is None:
        raise InputError("filter_trajectories: nothing to do (both filters off)")
    tab, tracked, seg = prepare(table, name)
    row_status = np.where(tracked, S.OK, tab[T.STATUS].to_numpy() if T.STATUS in tab.columns else S.OK).astype(np.int64)
    alive = tracked.copy()
    cuts: list[pd.DataFrame] = []
    min_frames = velocity.min_frames if velocity is not None else 3
    _min_frames(alive, seg, min_frames, row_status, tab, cuts, "min_frames")
    if not alive.any():
        raise InputError(f"{name}: every trajectory is shorter than min frame ({min_frames})")
    thresholds: dict = {"min_frames": min_frames}
    suggestions: dict = {}
    if velocity is not None:
        sug = FT.suggest_velocity_thresholds(tab, alive, seg)
        suggestions["velocity"] = sug
        used = {
            "max_velocity": velocity.max_velocity or sug["max_velocity"]["suggested"],
            "max_acceleration": velocity.max_acceleration or sug["max_acceleration"]["suggested"],
        }
        thresholds["velocity"] = used
        opts = VelocityFilterOptions(min_frames, used["max_velocity"], used["max_acceleration"])
        velocity_acceleration_filter(tab, alive, seg, opts, row_status, cuts)
    if uniformity is not None and alive.any():
        given = uniformity.thresholds()
        if given["voxel_size"] is not None:
            FT.check_voxel_size(tab, alive, given["voxel_size"], name)
        fixed = {k: given.pop(k) for k in NOT_DERIVED if k in given}
        sug = FT.suggest_uniformity_parameters(
            tab,
            alive,
            seg,
            method=uniformity.method,
            velocity_model=uniformity.velocity_model,
            **{k: v for k, v in given.items() if v is not None},
        )
        suggestions["uniformity"] = sug
        used = {k: (given[k] if given[k] is not None else sug[k]["suggested"]) for k in given} | fixed
        FT.check_voxel_size(tab, alive, used["voxel_size"], name)
        thresholds["uniformity"] = {**used, "method": uniformity.method}
        used = {k: v for k, v in used.items() if k in UniformityFilterOptions.__dataclass_fields__}
        uniformity_filter(tab, alive, seg, UniformityFilterOptions(**used, method=uniformity.method), row_status, cuts)
    _min_frames(alive, seg, min_frames, row_status, tab, cuts, "min_frames")
    removed = tracked & ~alive
    cut_df = pd.concat(cuts, ignore_index=True) if cuts else pd.DataFrame(columns=CUT_COLUMNS)
    cut_df = cut_df.sort_values(["trajectory", "frame"], kind="stable").reset_index(drop=True)
    return FilterResult(tab, removed, row_status, cut_df, thresholds, suggestions)


def _trajectory_stats(table: pd.DataFrame) -> tuple[int, int, float, float]:
    """(frames, trajectories, mean trajectories per frame, mean length [frames]) of the tracked rows."""
    tab = T.tracked_rows(table)
    if len(tab) == 0:
        return 0, 0, 0.0, float("nan")
    tab = tab.sort_values(["point_id", "frame"], kind="stable")
    seg = T.segment_ids(tab["point_id"].to_numpy(), tab["frame"].to_numpy())
    n_traj = int(seg.max()) + 1
    frames = int(tab["frame"].nunique())
    return frames, n_traj, len(tab) / frames, len(tab) / n_traj


def table_7_3(before: pd.DataFrame, after: pd.DataFrame | FilterResult, name: str = "synthetic") -> pd.DataFrame:
    """Table 7.3 for one sequence: processed frames, trajectories, average per frame, average length [frames],
    trajectories after filtering and their average length (column names as ``data/thesis/table_7.3.csv``)."""
    if isinstance(after, FilterResult):
        after = after.filtered()
    f0, n0, pf0, l0 = _trajectory_stats(before)
    _, n1, _, l1 = _trajectory_stats(after)
    return pd.DataFrame(
        [
            {
                "sequence": name,
                "frames": f0,
                "trajectories": n0,
                "per_frame": pf0,
                "length_frames": l0,
                "after_filtering": n1,
                "length_after_filtering_frames": l1,
            }
        ]
    )
