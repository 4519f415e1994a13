"""Motions of the articulated body (thesis 7.7): a walking gait and an upper-body pitch ("baseball").

Time ``t`` is in frames (fields of an interlaced frame are half a frame apart); a motion is a smooth
function of t, so any instant can be rendered. Angles below in degrees (converted to rad in code).

- ``walking``: a person walking along +X, parallel to the cameras (on the −Y side), 1.1 s gait cycle
  (27.5 frames at 25 Hz: 55 frames = two cycles), 1.1 m/s; sagittal hip / knee / ankle curves through
  normal-gait keypoints (:data:`GAIT_KEYS`: hip +27…−10°, knee ≤ 62° in swing, ankle −16…+10°), arm swing
  opposite to the legs (±18° at the shoulder, elbow 15…30°), pelvis rotation ±5° with trunk
  counter-rotation, lateral sway ±20 mm. The body's height keeps the supporting feet on the floor and no
  foot dips below it (:func:`walking_pose`); that makes the vertical motion (≈ 30 mm).
- ``pitch``: a person facing the cameras throws: set position (hands together at the chest), wind-up
  (body turned 40° away, the right arm cocked), release and follow-through (the trunk bends forward and
  turns 40° the other way, the right arm swings across the body to the left hip), recovery. Keyframes
  joined by clamped cubic splines (C², at rest at both ends). 71 frames at 25 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dapuzzo_nb.errors import InputError

from .body import SIDES, BodyPose, HumanBody, rotation

D = math.radians


def limb(flex: float, abd: float = 0.0, twist: float = 0.0, side: float = -1.0) -> np.ndarray:
    """Rotation of a hanging limb (arm or thigh) relative to its parent [rad]: ``flex`` swings it forward,
    ``abd`` outward (sideways), ``twist`` turns it about its long axis outward (external rotation);
    ``side`` −1 right, +1 left."""
    return rotation("x", -flex) @ rotation("y", -side * abd) @ rotation("z", side * twist)


def trunk(flex: float = 0.0, bend: float = 0.0, twist: float = 0.0) -> np.ndarray:
    """Rotation of a spine / neck / head bone [rad]: ``flex`` forward, ``bend`` to the person's left, ``twist``
    to the left (about the vertical)."""
    return rotation("z", twist) @ rotation("x", flex) @ rotation("y", bend)


def _vm(phase, mu, kappa):
    """A smooth periodic bump (von Mises) of the gait phase, 1 at ``mu``."""
    return math.exp(kappa * (math.cos(2 * math.pi * (phase - mu)) - 1.0))


@dataclass(frozen=True)
class Motion:
    """A motion preset: default frames, frame rate, floor height [mm] and rig."""

    name: str
    frames: int
    frame_rate_hz: float
    floor_z_mm: float
    rig: str
    description: str


MOTIONS = {
    "walking": Motion("walking", 55, 25.0, -880.0, "walking-pair", "walking along +X parallel to the cameras"),
    "pitch": Motion("pitch", 71, 25.0, -1150.0, "baseball-triplet", "upper-body pitch facing the cameras"),
}
MOTION_NAMES = tuple(MOTIONS)


def motion(name: str) -> Motion:
    try:
        return MOTIONS[name]
    except KeyError:
        raise InputError(f"unknown motion {name!r}; known motions: {', '.join(MOTION_NAMES)}") from None


# --- walking ------------------------------------------------------------------------------------

WALK_CYCLE_S = 1.1
WALK_SPEED_MM_S = 1100.0
WALK_PHASE0 = 0.1  # gait phase of the right leg at frame 0
TOE_OFF = 0.62
SUPPORT_RAMP = 0.2  # the phases over which a foot takes over / hands over the body
#: sagittal gait curves [deg] at gait-cycle phases (0 = heel strike, toe-off at 0.62), after normal gait data
#: (Winter): hip flexion, knee flexion, ankle dorsiflexion; joined by periodic cubic splines
GAIT_KEYS = {
    "hip": ((0.0, 25.0), (0.15, 18.0), (0.3, 2.0), (0.5, -10.0), (0.6, -4.0), (0.75, 20.0), (0.87, 27.0)),
    "knee": (
        (0.0, 3.0),
        (0.13, 17.0),
        (0.3, 7.0),
        (0.42, 6.0),
        (0.5, 16.0),
        (0.6, 40.0),
        (0.72, 62.0),
        (0.85, 32.0),
        (0.95, 5.0),
    ),
    "ankle": ((0.0, 0.0), (0.08, -6.0), (0.3, 6.0), (0.45, 9.0), (0.52, 4.0), (0.62, -16.0), (0.72, -4.0), (0.9, 1.0)),
}
_GAIT = {}


def gait_curve(name: str, phase: float) -> float:
    """The periodic gait curve ``name`` (hip, knee, ankle) [deg] at a gait-cycle phase."""
    if name not in _GAIT:
        from scipy.interpolate import CubicSpline

        k = np.array(GAIT_KEYS[name] + ((1.0, GAIT_KEYS[name][0][1]),))
        _GAIT[name] = CubicSpline(k[:, 0], k[:, 1], bc_type="periodic")
    return float(_GAIT[name](phase % 1.0))


def walking_rotations(t: float, frame_rate_hz: float = 25.0) -> tuple[dict, float, float, float]:
    """(bone rotations, root yaw [rad], vertical offset [mm] (0: the floor contact sets it), lateral sway [mm])
    of the walk at frame t."""
    tau = float(t) / frame_rate_hz
    ph_r = tau / WALK_CYCLE_S + WALK_PHASE0
    rot = {}
    for s, side in SIDES:
        ph = ph_r if s == "r" else ph_r + 0.5
        hip, knee, ankle = (gait_curve(n, ph) for n in ("hip", "knee", "ankle"))
        rot[f"thigh_{s}"] = limb(D(hip), D(2.0), 0.0, side)
        rot[f"shin_{s}"] = rotation("x", D(knee))
        rot[f"foot_{s}"] = rotation("x", -D(ankle))
        arm = 4.0 - 18.0 * math.cos(2 * math.pi * ph)
        elbow = 15.0 + 15.0 * (0.5 - 0.5 * math.cos(2 * math.pi * (ph + 0.5)))
        rot[f"upperarm_{s}"] = limb(D(arm), D(3.0), D(5.0), side)
        rot[f"forearm_{s}"] = rotation("x", -D(elbow))
        rot[f"hand_{s}"] = rotation("x", -D(5.0))
    c = math.cos(2 * math.pi * ph_r)
    pelvis_yaw = -D(5.0) * c
    rot["pelvis"] = trunk(D(2.0), 0.0, 0.0)
    rot["abdomen"] = trunk(D(1.0), 0.0, D(3.0) * c)
    rot["chest"] = trunk(D(1.0), 0.0, D(4.0) * c)
    rot["neck"] = trunk(D(-2.0), 0.0, -D(1.0) * c)
    rot["head"] = trunk(D(-1.0), 0.0, 0.0)
    bounce = 0.0  # the floor contact below makes the vertical motion
    sway = -20.0 * math.sin(2 * math.pi * ph_r)
    return rot, pelvis_yaw, bounce, sway


def _sole_points(body: HumanBody) -> tuple[np.ndarray, np.ndarray]:
    """Rest-frame points on the lower half of both feet (for floor contact) and their part indices."""
    key = "sole_points"
    if key not in body._cache:
        names = body.part_names
        pts, parts = [], []
        for s, _ in SIDES:
            i = names.index(f"foot_{s}")
            p = body.parts[i]
            a, b = np.asarray(p.a_mm), np.asarray(p.b_mm)
            for u in np.linspace(-0.25, 1.25, 25):
                c = a + u * (b - a)
                r = p.radii_mm[0] + min(max(u, 0), 1) * (p.radii_mm[1] - p.radii_mm[0])
                for ang in np.linspace(-1.2, 1.2, 9):
                    pts.append(c + (r * math.sin(ang), 0.0, -r * p.scale[0] * math.cos(ang)))
                    parts.append(i)
        body._cache[key] = (np.array(pts), np.array(parts))
    return body._cache[key]


def support_weights(t: float, frame_rate_hz: float = 25.0) -> dict[str, float]:
    """How much each foot carries the body at frame t: 1 in single stance, 0 in swing, handed over smoothly
    (smoothstep) around double support (phase 0…0.2 of the leading, 0.42…0.62 of the trailing leg)."""
    ph = (float(t) / frame_rate_hz / WALK_CYCLE_S + WALK_PHASE0) % 1.0
    out = {}
    for s, p in (("r", ph), ("l", (ph + 0.5) % 1.0)):
        if p < SUPPORT_RAMP:
            u = p / SUPPORT_RAMP
        elif p < TOE_OFF - SUPPORT_RAMP:
            u = 1.0
        elif p < TOE_OFF:
            u = (TOE_OFF - p) / SUPPORT_RAMP
        else:
            u = 0.0
        out[s] = u * u * (3.0 - 2.0 * u)
    return out


def _foot_low(body: HumanBody, pose: BodyPose, side: str) -> float:
    pts, parts = _sole_points(body)
    k = body.part_names.index(f"foot_{side}")
    return float(pose.to_world(pts[parts == k], parts[parts == k])[:, 2].min())


def _lift(body, rot, R, root, side, floor_z_mm):
    """Fold the leg on ``side`` (hip flexion δ, knee flexion 2δ, ankle −δ: the foot keeps its orientation and
    rises in every gait phase) just enough that the foot clears the floor (bisection on δ in 0…30°)."""
    names = (f"thigh_{side}", f"shin_{side}", f"foot_{side}")
    base = [rot[n] for n in names]
    lo, hi = 0.0, D(30.0)

    def fold(d):
        for n, b, r in zip(names, base, (rotation("x", -d), rotation("x", 2 * d), rotation("x", -d))):
            rot[n] = b @ r

    for _ in range(30):
        mid = 0.5 * (lo + hi)
        fold(mid)
        if _foot_low(body, body.pose(rot, R, root), side) < floor_z_mm - 1e-6:
            lo = mid
        else:
            hi = mid
    fold(hi)


def walking_pose(body: HumanBody, t: float, floor_z_mm: float = -880.0, frame_rate_hz: float = 25.0) -> BodyPose:
    """The walk at frame t. The body is as high as the supporting feet need to rest on the floor (the largest
    need, each foot's need lowered by (1 − weight) · 30 mm, :func:`support_weights`: continuous in t); a foot
    that would still dip below the floor folds its leg just enough to clear it (:func:`_lift`)."""
    rot, yaw, bounce, sway = walking_rotations(t, frame_rate_hz)
    x = -1300.0 + WALK_SPEED_MM_S * float(t) / frame_rate_hz
    R = rotation("z", D(90.0) + yaw)
    z0 = body.joints["pelvis"][1][2] + floor_z_mm + bounce
    pose = body.pose(rot, R, (x, sway, z0))
    w = support_weights(t, frame_rate_hz)
    z = z0 + max((floor_z_mm - _foot_low(body, pose, s)) - (1.0 - w[s]) * 30.0 for s in ("r", "l"))
    pose = body.pose(rot, R, (x, sway, z))
    for side in ("r", "l"):
        if _foot_low(body, pose, side) >= floor_z_mm - 1e-6:
            continue
        _lift(body, rot, R, (x, sway, z), side, floor_z_mm)
        pose = body.pose(rot, R, (x, sway, z))
    return pose


# --- pitch --------------------------------------------------------------------------------------

# keyframes: frame → angles [deg]; names: root yaw (+ turns the body to its left), spine flex / twist,
# right and left shoulder (flex, abd, twist), elbows, knees
_PITCH_KEYS = (
    # t, yaw, flex, twist, sh_r (flex, abd, tw), el_r, sh_l (flex, abd, tw), el_l, knee
    (0, 0, 3, 0, (35, -15, 10), 105, (35, -15, 10), 105, 8),
    (12, -12, 0, -5, (30, 10, 20), 100, (40, -5, 10), 95, 10),
    (26, -40, -5, -15, (-15, 85, 90), 95, (70, 15, 0), 30, 15),
    (40, 20, 20, 15, (60, 95, 40), 45, (15, 35, 0), 95, 20),
    (50, 40, 40, 15, (75, -30, 10), 25, (-20, 20, 0), 60, 25),
    (60, 25, 25, 8, (45, -15, 0), 40, (5, 15, 0), 40, 15),
    (70, 10, 10, 3, (15, 10, 0), 30, (10, 10, 0), 30, 8),
)


def _pitch_splines():
    from scipy.interpolate import CubicSpline

    rows = []
    for t, yaw, flex, tw, shr, elr, shl, ell, knee in _PITCH_KEYS:
        rows.append([t, yaw, flex, tw, *shr, elr, *shl, ell, knee])
    a = np.array(rows, float)
    return CubicSpline(a[:, 0], a[:, 1:], axis=0, bc_type="clamped")


_PITCH = {}


def pitch_rotations(t: float) -> tuple[dict, float]:
    """(bone rotations, root yaw [rad]) of the pitch at frame t (t outside 0…70 is clamped)."""
    if "s" not in _PITCH:
        _PITCH["s"] = _pitch_splines()
    tt = min(max(float(t), _PITCH_KEYS[0][0]), _PITCH_KEYS[-1][0])
    yaw, flex, tw, fr, ar, twr, er, fl, al, twl, el, knee = (D(v) for v in _PITCH["s"](tt))
    rot = {
        "pelvis": trunk(0.35 * flex, 0.0, 0.0),
        "abdomen": trunk(0.35 * flex, 0.0, 0.5 * tw),
        "chest": trunk(0.3 * flex, 0.0, 0.5 * tw),
        "neck": trunk(-0.3 * flex, 0.0, -0.35 * (yaw + tw)),
        "head": trunk(-0.3 * flex, 0.0, -0.35 * (yaw + tw)),
        "upperarm_r": limb(fr, ar, twr, -1.0),
        "forearm_r": rotation("x", -er),
        "hand_r": rotation("x", -D(10.0)),
        "upperarm_l": limb(fl, al, twl, 1.0),
        "forearm_l": rotation("x", -el),
        "hand_l": rotation("x", -D(10.0)),
    }
    for s, side in SIDES:
        rot[f"thigh_{s}"] = limb(0.5 * knee + 0.35 * flex, D(8.0), 0.0, side)
        rot[f"shin_{s}"] = rotation("x", knee)
        rot[f"foot_{s}"] = rotation("x", -0.5 * knee)
    return rot, yaw


def pitch_pose(body: HumanBody, t: float, floor_z_mm: float = -1150.0) -> BodyPose:
    rot, yaw = pitch_rotations(t)
    rest_root = body.joints["pelvis"][1]
    pose = body.pose(rot, rotation("z", yaw), (0.0, 0.0, rest_root[2] + floor_z_mm))
    pts, parts = _sole_points(body)
    low = float(pose.to_world(pts, parts)[:, 2].min())
    return body.pose(rot, rotation("z", yaw), (0.0, 0.0, rest_root[2] + floor_z_mm + (floor_z_mm - low)))


def motion_pose(body: HumanBody, name: str, t: float) -> BodyPose:
    """The body posed at frame ``t`` of motion ``name`` (see :data:`MOTIONS`)."""
    m = motion(name)
    if not math.isfinite(float(t)):
        raise InputError(f"motion time must be finite, got {t!r}")
    if name == "walking":
        return walking_pose(body, t, m.floor_z_mm, m.frame_rate_hz)
    return pitch_pose(body, t, m.floor_z_mm)
