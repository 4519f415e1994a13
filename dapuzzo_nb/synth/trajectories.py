"""Synthetic trajectory tables with exact truth: material points of moving surfaces plus tracking noise.

The tables have the layout of :mod:`dapuzzo_nb.tracking.table` (what ``dapuzzo track`` writes) and are the
"correct tracked sets" on which the trajectory filters, key-points and exports are validated
(:mod:`dapuzzo_nb.synth.false_tracks` injects labelled errors into them).

A *material point* is a fixed point of the moving surface, given by material coordinates ``m`` (3 numbers
per point whose meaning depends on the surface):

- :class:`HeadSurface` — the dummy head of :mod:`dapuzzo_nb.synth.head` moving as
  :func:`dapuzzo_nb.synth.head_motion.frame_motion` (a nod, a turn, a drift and the mouth opening: non-rigid).
  ``m`` is a unit head-frame direction; the object position at frame f is the surface point of that
  frame's head in that direction, posed by the frame's rotation and translation.
- :class:`ArmSurface` — a rigid articulated two-segment arm (upper arm and forearm cylinders) swinging in
  the frontal plane with a moving shoulder; ``m = (segment, s [mm along the axis], θ [rad about it])``.
  It has joint truth (shoulder, elbow, wrist).

Tracking (``make_trajectories``): trajectories start on the first frame at random visible material points,
end with a per-frame probability (lost points, thesis fig. 7.13) with a tracker status row, and lost ones are
replaced by new trajectories (``origin`` 1, the density refill of thesis 7.2.1). Noise: white Gaussian with
the covariance written into ``sigma_*`` (larger along the depth axis Y, the cameras' side) plus a random walk
(the drift of incremental tracking, anchors.md §6), both in units of the object-space pixel footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.status import TRACK_SEARCH_FAILED, TRACK_TEMPORAL_REJECTED
from dapuzzo_nb.tracking import table as T

from .head import DummyHead

__all__ = [
    "HeadSurface",
    "ArmSurface",
    "TrackingNoise",
    "SyntheticTrajectories",
    "make_trajectories",
    "head_trajectories",
    "arm_trajectories",
]


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tangent_basis(u):
    """Two unit tangents (n, 3) ⊥ the unit vectors u (n, 3)."""
    ref = np.where(np.abs(u[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = _unit(np.cross(u, ref))
    t2 = np.cross(u, t1)
    return t1, t2


class HeadSurface:
    """The dummy head in motion (material coordinates: unit head-frame directions).

    frames: sequence length given to ``frame_motion`` (its mouth cycle). speed: time factor (2 = the same
    motion twice as fast). visible_half_angle_deg: material points are drawn within this angle of the face
    direction (−Y), the side the thesis rigs see.
    """

    kind = "head"
    joint_names: tuple[str, ...] = ()

    def __init__(self, frames: int, *, speed: float = 1.0, head: DummyHead | None = None, visible_half_angle_deg=60.0):
        from .head_motion import frame_motion

        if not (speed > 0):
            raise InputError(f"HeadSurface: speed must be > 0, got {speed}")
        self.frames = int(frames)
        self.speed = float(speed)
        self.rest = (head or DummyHead()).rest()
        self.cos_visible = math.cos(math.radians(float(visible_half_angle_deg)))
        self._motion = frame_motion
        self._cache: dict[int, tuple] = {}

    def posed(self, frame: int) -> DummyHead:
        """The head of ``frame`` (mouth opening and pose)."""
        _, (R, t) = self._frame(frame)
        return self._frame(frame)[0].with_pose(R, t)

    def _frame(self, frame: int):
        """(the frame's unposed head — its mouth opening —, (rotation, translation))."""
        f = int(frame)
        if f not in self._cache:
            m = self._motion(f * self.speed, self.frames)
            self._cache[f] = (self.rest.replace(mouth_open=m["mouth_open"]), (m["rotation"], m["translation_mm"]))
        return self._cache[f]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((0, 3))
        while len(out) < n:
            d = _unit(rng.standard_normal((4 * n + 16, 3)))
            out = np.vstack([out, d[-d[:, 1] >= self.cos_visible]])
        return out[:n]

    def positions(self, m: np.ndarray, frame: int) -> np.ndarray:
        """Object positions of material points m at ``frame``: R (surface point of the frame's head along m) + t."""
        if len(m) == 0:
            return np.empty((0, 3))
        head, (R, t) = self._frame(frame)
        return head.surface_points(np.ascontiguousarray(m, float)) @ np.asarray(R).T + np.asarray(t)

    def slide(self, m: np.ndarray, direction_rad: np.ndarray, distance_mm: np.ndarray) -> np.ndarray:
        """Material coordinates moved ``distance_mm`` along the surface in tangent direction ``direction_rad``."""
        u = _unit(np.asarray(m, float))
        t1, t2 = _tangent_basis(u)
        t = np.cos(direction_rad)[:, None] * t1 + np.sin(direction_rad)[:, None] * t2
        r = np.linalg.norm(self.rest.surface_points(u) - np.asarray(self.rest.centre_mm), axis=1)
        ang = np.asarray(distance_mm, float) / r
        return _unit(np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * t)

    def joints(self, frame: int) -> dict[str, np.ndarray]:
        return {}

    def scene_centre_mm(self) -> np.ndarray:
        return np.asarray(self.rest.centre_mm) - np.array([0.0, 60.0, 0.0])


@dataclass(frozen=True)
class ArmMotion:
    """Two-segment arm swinging in the X–Z plane (lengths mm, angles rad, periods frames).

    Upper-arm angle from the downward vertical α = alpha0 + alpha_amp sin(2π f / alpha_period); elbow flexion
    β = beta0 + beta_amp (1 − cos(2π f / beta_period)) / 2; the shoulder sways by sway_mm sin(2π f / sway_period)
    along X and rises 0.3 sway_mm along Z.
    """

    shoulder_mm: tuple[float, float, float] = (180.0, 0.0, 400.0)
    upper_length_mm: float = 300.0
    fore_length_mm: float = 270.0
    upper_radius_mm: float = 45.0
    fore_radius_mm: float = 36.0
    alpha0: float = 0.35
    alpha_amp: float = 0.7
    alpha_period: float = 40.0
    beta0: float = 0.25
    beta_amp: float = 1.2
    beta_period: float = 28.0
    sway_mm: float = 25.0
    sway_period: float = 55.0


class ArmSurface:
    """Rigid articulated two-segment arm (cylinders); material m = (segment 0|1, s [mm], θ [rad]).

    θ is measured about the segment axis from the direction toward the cameras (−Y); visible_half_angle_deg
    limits the sampled θ. ``scale``: every length × scale (e.g. 0.001 for a table in metres).
    """

    kind = "arm"
    joint_names = ("shoulder", "elbow", "wrist")

    def __init__(
        self, motion: ArmMotion | None = None, *, speed: float = 1.0, scale: float = 1.0, visible_half_angle_deg=75.0
    ):
        if not (speed > 0 and scale > 0):
            raise InputError(f"ArmSurface: speed and scale must be > 0, got {speed}, {scale}")
        self.motion = motion or ArmMotion()
        self.speed = float(speed)
        self.scale = float(scale)
        self.theta_max = math.radians(float(visible_half_angle_deg))

    def _pose(self, frame):
        mo, f = self.motion, float(frame) * self.speed
        a = mo.alpha0 + mo.alpha_amp * math.sin(2 * math.pi * f / mo.alpha_period)
        b = mo.beta0 + mo.beta_amp * (1 - math.cos(2 * math.pi * f / mo.beta_period)) / 2
        sw = mo.sway_mm * math.sin(2 * math.pi * f / mo.sway_period)
        S = np.asarray(mo.shoulder_mm, float) + np.array([sw, 0.0, 0.3 * sw])
        u1 = np.array([math.sin(a), 0.0, -math.cos(a)])
        u2 = np.array([math.sin(a + b), 0.0, -math.cos(a + b)])
        E = S + mo.upper_length_mm * u1
        W = E + mo.fore_length_mm * u2
        return S, E, W, u1, u2

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        mo = self.motion
        area = np.array([mo.upper_radius_mm * mo.upper_length_mm, mo.fore_radius_mm * mo.fore_length_mm])
        seg = (rng.random(n) < area[1] / area.sum()).astype(float)
        length = np.where(seg == 0, mo.upper_length_mm, mo.fore_length_mm)
        s = rng.random(n) * length
        th = (2 * rng.random(n) - 1) * self.theta_max
        return np.stack([seg, s, th], axis=1)

    def positions(self, m: np.ndarray, frame: int) -> np.ndarray:
        m = np.asarray(m, float)
        S, E, W, u1, u2 = self._pose(frame)
        n1 = np.array([0.0, -1.0, 0.0])
        seg = m[:, 0] > 0.5
        start = np.where(seg[:, None], E, S)
        axis = np.where(seg[:, None], u2, u1)
        rad = np.where(seg, self.motion.fore_radius_mm, self.motion.upper_radius_mm)
        n2 = np.cross(axis, n1)
        p = start + m[:, 1:2] * axis + rad[:, None] * (np.cos(m[:, 2:3]) * n1 + np.sin(m[:, 2:3]) * n2)
        return p * self.scale

    def slide(self, m: np.ndarray, direction_rad: np.ndarray, distance_mm: np.ndarray) -> np.ndarray:
        m = np.array(m, float)
        seg = m[:, 0] > 0.5
        rad = np.where(seg, self.motion.fore_radius_mm, self.motion.upper_radius_mm)
        length = np.where(seg, self.motion.fore_length_mm, self.motion.upper_length_mm)
        d = np.asarray(distance_mm, float) / self.scale
        m[:, 1] = np.clip(m[:, 1] + d * np.cos(direction_rad), 0.0, length)
        m[:, 2] = m[:, 2] + d * np.sin(direction_rad) / rad
        return m

    def joints(self, frame: int) -> dict[str, np.ndarray]:
        S, E, W, _, _ = self._pose(frame)
        return {"shoulder": S * self.scale, "elbow": E * self.scale, "wrist": W * self.scale}

    def scene_centre_mm(self) -> np.ndarray:
        S, E, _, _, _ = self._pose(0)
        return E * self.scale


@dataclass(frozen=True)
class TrackingNoise:
    """Tracking noise in units of the object-space pixel footprint ``px_mm``.

    sigma_px: white noise σ along X and Z; depth_factor: σ_Y / σ_X (depth is worse determined);
    sigma_spread: per-trajectory σ factor drawn log-uniformly in [1/spread, spread];
    drift_px: random-walk step σ per frame and axis (incremental tracking drift);
    loss_per_frame: probability that a trajectory is lost at a frame (and replaced by a new one).
    """

    sigma_px: float = 0.1
    depth_factor: float = 2.0
    sigma_spread: float = 1.5
    drift_px: float = 0.03
    loss_per_frame: float = 0.03

    def __post_init__(self):
        for k in ("sigma_px", "depth_factor", "sigma_spread", "drift_px", "loss_per_frame"):
            v = float(getattr(self, k))
            if not math.isfinite(v) or v < 0:
                raise InputError(f"TrackingNoise.{k} must be a finite number >= 0, got {v}")
        if self.sigma_spread < 1 or self.depth_factor <= 0 or self.loss_per_frame >= 1:
            raise InputError("TrackingNoise: sigma_spread >= 1, depth_factor > 0 and loss_per_frame < 1 required")


@dataclass
class SyntheticTrajectories:
    """A synthetic trajectory table with exact truth.

    table: the trajectory table (tracked rows status 0, one end row per lost trajectory). truth: (n, 3)
    noise-free position of each row's *original* material point (NaN on end rows). material: (n, 3) material
    coordinates of each row's original point. label: (n,) str, "" for correct rows ("jump", "slip", …
    after :func:`dapuzzo_nb.synth.false_tracks.inject_errors`). false: (n,) bool, rows that are wrong (see
    inject_errors). white, drift: (n, 3) the noise realisations. sigma: (n, 3) the white noise σ per axis.
    px_mm: object-space pixel footprint. injections: one row per injected error (point_id, kind, onset_frame,
    size_px: jump distance, slip per frame or random-walk step [px]; size_mm the same in mm).
    """

    name: str
    surface: object
    table: pd.DataFrame
    truth: np.ndarray
    material: np.ndarray
    white: np.ndarray
    drift: np.ndarray
    sigma: np.ndarray
    px_mm: float
    frame_rate_hz: float
    frames: int
    label: np.ndarray = field(default=None)
    false: np.ndarray = field(default=None)
    injections: pd.DataFrame = field(default=None)

    def __post_init__(self):
        n = len(self.table)
        if self.label is None:
            self.label = np.full(n, "", dtype=object)
        if self.false is None:
            self.false = np.zeros(n, bool)
        if self.injections is None:
            self.injections = pd.DataFrame(columns=["point_id", "kind", "onset_frame", "size_px", "size_mm"])

    @property
    def tracked(self) -> np.ndarray:
        return self.table[T.STATUS].to_numpy() == 0

    def joints(self) -> pd.DataFrame:
        """Joint truth (joint, frame, X, Y, Z) [mm]; empty for a surface without joints."""
        rows = []
        for f in range(self.frames):
            for name, p in self.surface.joints(f).items():
                rows.append((name, f, *p))
        return pd.DataFrame(rows, columns=["joint", "frame", "X", "Y", "Z"])

    def material_truth(self, m, frames) -> np.ndarray:
        """Noise-free positions (len(frames), 3) of one material point ``m`` at ``frames``."""
        m = np.asarray(m, float).reshape(1, 3)
        return np.vstack([self.surface.positions(m, int(f)) for f in frames])


def make_trajectories(
    surface,
    frames: int,
    n_points: int,
    *,
    px_mm: float,
    noise: TrackingNoise | None = None,
    frame_rate_hz: float = 25.0,
    seed: int = 0,
    name: str = "synthetic",
    min_length: int = 1,
) -> SyntheticTrajectories:
    """Track ``n_points`` material points of ``surface`` through ``frames`` frames (see the module docstring).

    px_mm: object-space size of one pixel [mm] (the noise unit). Trajectories of fewer than ``min_length``
    frames are not generated (1: any).
    """
    frames, n_points = int(frames), int(n_points)
    if frames < 2 or n_points < 1:
        raise InputError(f"make_trajectories: frames >= 2 and n_points >= 1 required, got {frames}, {n_points}")
    if not (px_mm > 0):
        raise InputError(f"make_trajectories: px_mm must be > 0, got {px_mm}")
    noise = noise or TrackingNoise()
    rng = np.random.default_rng(seed)
    # --- lifetimes: n_points alive at every frame, lost ones replaced -------------------------------
    starts, ends = [], []
    alive_end = np.full(n_points, -1)
    for f in range(frames):
        new = alive_end < f
        k = int(new.sum())
        if k:
            life = rng.geometric(noise.loss_per_frame, k) if noise.loss_per_frame > 0 else np.full(k, frames)
            life = np.maximum(life, min_length)
            e = np.minimum(f + life - 1, frames - 1)
            starts.append(np.full(k, f))
            ends.append(e)
            alive_end[new] = e
    start = np.concatenate(starts)
    end = np.concatenate(ends)
    n_traj = len(start)
    mat = surface.sample(n_traj, rng)
    length = end - start + 1
    lost = end < frames - 1
    n_rows = int(length.sum() + lost.sum())
    tid = np.repeat(np.arange(n_traj), length + lost)
    first = np.repeat(np.cumsum(length + lost) - (length + lost), length + lost)
    frame = start[tid] + (np.arange(n_rows) - first)
    is_end = frame > end[tid]
    # --- noise -------------------------------------------------------------------------------------
    spread = np.exp(rng.uniform(-1, 1, n_traj) * math.log(max(noise.sigma_spread, 1.0)))
    sig = noise.sigma_px * px_mm * spread[:, None] * np.array([1.0, noise.depth_factor, 1.0])
    sigma = sig[tid]
    white = rng.standard_normal((n_rows, 3)) * sigma
    steps = rng.standard_normal((n_rows, 3)) * noise.drift_px * px_mm
    steps[frame == start[tid]] = 0.0
    steps[is_end] = 0.0
    drift = _cumsum_by_group(steps, tid)
    # --- positions -----------------------------------------------------------------------------------
    material = mat[tid]
    truth = np.full((n_rows, 3), np.nan)
    ok = ~is_end
    for f in range(frames):
        r = np.flatnonzero(ok & (frame == f))
        truth[r] = surface.positions(material[r], f)
    xyz = truth + white + drift
    status = np.zeros(n_rows, np.int64)
    reasons = np.array([TRACK_SEARCH_FAILED, TRACK_TEMPORAL_REJECTED])
    status[is_end] = reasons[rng.integers(0, 2, int(is_end.sum()))]
    xyz[is_end] = np.nan
    tab = pd.DataFrame(
        {
            "point_id": tid.astype(np.int64),
            "frame": frame.astype(np.int64),
            "X": xyz[:, 0],
            "Y": xyz[:, 1],
            "Z": xyz[:, 2],
            "sigma_X": np.where(is_end, np.nan, sigma[:, 0]),
            "sigma_Y": np.where(is_end, np.nan, sigma[:, 1]),
            "sigma_Z": np.where(is_end, np.nan, sigma[:, 2]),
            "cov_XY": np.where(is_end, np.nan, 0.0),
            "cov_XZ": np.where(is_end, np.nan, 0.0),
            "cov_YZ": np.where(is_end, np.nan, 0.0),
            "status": status,
            "origin": np.where(start[tid] > 0, T.ORIGIN_REFILL, T.ORIGIN_FIRST_CLOUD).astype(np.int64),
        }
    )
    return SyntheticTrajectories(
        name=name,
        surface=surface,
        table=tab,
        truth=truth,
        material=material,
        white=white,
        drift=drift,
        sigma=sigma,
        px_mm=float(px_mm),
        frame_rate_hz=float(frame_rate_hz),
        frames=frames,
    )


def _cumsum_by_group(x: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Cumulative sum of rows of x within runs of equal ``group`` (rows of a group contiguous)."""
    c = np.cumsum(x, axis=0)
    first = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    offset = np.zeros_like(x)
    base = np.vstack([np.zeros((1, x.shape[1])), c[first[1:] - 1]])
    counts = np.diff(np.r_[first, len(group)])
    offset = np.repeat(base, counts, axis=0)
    return c - offset


def _rig_px_mm(rig_name: str, centre_mm) -> float:
    """Object-space pixel footprint [mm] of a thesis rig at ``centre_mm`` (mean over its cameras)."""
    from .rigs import rig

    cams = rig(rig_name)
    d = [np.linalg.norm(np.asarray(centre_mm) - c.projection_centre_mm) * c.pixel_mm[0] / c.c_mm for c in cams]
    return float(np.mean(d))


def head_trajectories(
    frames: int = 30,
    n_points: int = 1500,
    *,
    speed: float = 1.0,
    noise: TrackingNoise | None = None,
    seed: int = 0,
    frame_rate_hz: float = 25.0,
) -> SyntheticTrajectories:
    """Material points of the moving dummy head seen by the validation triplet (≈ 0.5 mm per pixel)."""
    surf = HeadSurface(frames, speed=speed)
    px = _rig_px_mm("validation-triplet", surf.scene_centre_mm())
    return make_trajectories(
        surf, frames, n_points, px_mm=px, noise=noise, frame_rate_hz=frame_rate_hz, seed=seed, name="head"
    )


def arm_trajectories(
    frames: int = 40,
    n_points: int = 1500,
    *,
    speed: float = 1.0,
    scale: float = 1.0,
    noise: TrackingNoise | None = None,
    seed: int = 0,
    frame_rate_hz: float = 50.0,
    motion: ArmMotion | None = None,
) -> SyntheticTrajectories:
    """Material points of the articulated arm seen by the baseball triplet (≈ 3 mm per pixel at 3 m).

    scale: all lengths × scale (0.001: the table is in metres; the pixel footprint scales with it).
    """
    surf = ArmSurface(motion, speed=speed, scale=scale)
    px = _rig_px_mm("baseball-triplet", surf.scene_centre_mm() / scale) * scale
    return make_trajectories(
        surf, frames, n_points, px_mm=px, noise=noise, frame_rate_hz=frame_rate_hz, seed=seed, name="arm"
    )
