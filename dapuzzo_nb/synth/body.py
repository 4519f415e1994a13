"""An articulated human body for the synthetic lab (the walking and baseball sequences of thesis 7.7).

A skeleton of 17 bones (pelvis, abdomen, chest, neck, head; upper arm, forearm, hand, thigh, shin and
foot on each side) carries 18 parts: round cones (two spheres and their tangent cone), linearly scaled
to elliptic sections for the torso, head, hands and feet (plus a nose). The skin is the implicit surface
of :mod:`dapuzzo_nb.synth.body_kernels`: the parts folded along the skeleton with a smooth union at each
joint (fading to a hard union at a distance ρ from the joint), closed and smooth (C¹) at the joints.

Frames: the *rest frame* (material coordinates) has the floor at z = 0, the body standing at x = y = 0,
facing −Y, Z up; the person's right side is at −X. A pose gives every bone a rotation relative to its
parent (in rest axes) and the pelvis a world position: X = o_bone + R_bone (m − o⁰_bone) for a material
point m rigidly attached to the bone. Material points near a joint (inside its blend zone) follow a
blend of the two bones (see body_kernels).

Units: millimetres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dapuzzo_nb.errors import InputError

from . import body_kernels as K

MATERIALS = ("skin", "hair", "shirt", "trousers", "shoes")
SKIN, HAIR, SHIRT, TROUSERS, SHOES = range(5)
SIDES = (("r", -1.0), ("l", 1.0))

#: bones: (name, parent, joint at the bone's origin), parents first
BONES: tuple[tuple[str, str | None, str], ...] = (
    ("pelvis", None, "pelvis"),
    ("abdomen", "pelvis", "lumbar"),
    ("chest", "abdomen", "thorax"),
    ("neck", "chest", "neck"),
    ("head", "neck", "atlas"),
    *(
        b
        for s, _ in SIDES
        for b in (
            (f"upperarm_{s}", "chest", f"shoulder_{s}"),
            (f"forearm_{s}", f"upperarm_{s}", f"elbow_{s}"),
            (f"hand_{s}", f"forearm_{s}", f"wrist_{s}"),
            (f"thigh_{s}", "pelvis", f"hip_{s}"),
            (f"shin_{s}", f"thigh_{s}", f"knee_{s}"),
            (f"foot_{s}", f"shin_{s}", f"ankle_{s}"),
        )
    ),
)
BONE_NAMES = tuple(b[0] for b in BONES)
BONE_INDEX = {n: i for i, n in enumerate(BONE_NAMES)}

_ARM_DIR = (math.sin(math.radians(15.0)), 0.0, -math.cos(math.radians(15.0)))  # (× side for x)


def _rest_joints() -> dict[str, tuple[str, np.ndarray]]:
    """Joint name → (bone it moves with, rest position [mm]) for a 1.75 m body."""
    j = {
        "pelvis": ("pelvis", (0.0, 0.0, 960.0)),
        "lumbar": ("abdomen", (0.0, 5.0, 1060.0)),
        "thorax": ("chest", (0.0, 10.0, 1250.0)),
        "bust": ("chest", (0.0, -20.0, 1330.0)),
        "neck": ("neck", (0.0, 25.0, 1460.0)),
        "atlas": ("head", (0.0, 15.0, 1570.0)),
        "head": ("head", (0.0, 2.0, 1648.0)),
        "nose": ("head", (0.0, -90.0, 1636.0)),
        "eye_r": ("head", (-32.0, -76.0, 1672.0)),
        "eye_l": ("head", (32.0, -76.0, 1672.0)),
    }
    for s, sx in SIDES:
        sh = np.array((172.0 * sx, 25.0, 1420.0))
        d = np.array((_ARM_DIR[0] * sx, 0.0, _ARM_DIR[2]))
        el = sh + 290.0 * d
        wr = el + 255.0 * d
        j[f"shoulder_{s}"] = (f"upperarm_{s}", sh)
        j[f"elbow_{s}"] = (f"forearm_{s}", el)
        j[f"wrist_{s}"] = (f"hand_{s}", wr)
        j[f"hand_{s}"] = (f"hand_{s}", wr + 85.0 * d)
        j[f"hip_{s}"] = (f"thigh_{s}", (90.0 * sx, 0.0, 915.0))
        j[f"knee_{s}"] = (f"shin_{s}", (95.0 * sx, 5.0, 485.0))
        j[f"ankle_{s}"] = (f"foot_{s}", (95.0 * sx, 20.0, 75.0))
        j[f"foot_{s}"] = (f"foot_{s}", (95.0 * sx, -60.0, 25.0))
    return {k: (b, np.asarray(p, float)) for k, (b, p) in j.items()}


@dataclass(frozen=True)
class Part:
    """One primitive: a round cone from ``a_mm`` (radius ``radii_mm[0]``) to ``b_mm`` (``radii_mm[1]``), rest frame.

    Its local frame: e3 along b − a (Z for a sphere), e1 = ``flat_axis`` made perpendicular to e3, e2 = e3 × e1;
    the canonical cone is scaled by ``scale`` = (s1, s2, s3) along (e1, e2, e3) about a (so the radius along
    e1 is s1 · r and the cone and its caps stretch by s3 along the axis). Material: ``materials[0]`` where
    (m − split_point) · split_normal < 0, ``materials[1]`` elsewhere.
    """

    name: str
    bone: str
    a_mm: tuple[float, float, float]
    b_mm: tuple[float, float, float]
    radii_mm: tuple[float, float]
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    flat_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    materials: tuple[int, int] = (SKIN, SKIN)
    split_point_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    split_normal: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Blend:
    """Smooth union of parts ``a`` and ``b`` around joint ``joint``: radius k0 [mm], fading out at ρ [mm]."""

    a: str
    b: str
    joint: str
    k_mm: float
    rho_mm: float


def _t(v):
    return tuple(float(x) for x in v)


def default_parts(joints) -> tuple[Part, ...]:
    P = {k: p for k, (_, p) in joints.items()}
    hc = P["head"]
    hair_n = np.array((0.0, 0.45, 0.9)) / np.linalg.norm((0.0, 0.45, 0.9))
    parts = [
        Part(
            "pelvis",
            "pelvis",
            (0, 5, 925),
            (0, 5, 925),
            (160, 160),
            (0.66, 1, 0.75),
            (0, 1, 0),
            (TROUSERS, SHIRT),
            (0, 0, 1010),
        ),
        Part("abdomen", "abdomen", (0, 0, 1100), (0, 0, 1100), (145, 145), (0.7, 1, 0.9), (0, 1, 0), (SHIRT, SHIRT)),
        Part("chest", "chest", (0, 5, 1200), (0, 5, 1390), (135, 158), (0.62, 1, 0.6), (0, 1, 0), (SHIRT, SHIRT)),
        Part("neck", "neck", (0, 25, 1440), (0, 15, 1580), (52, 48)),
        Part(
            "head",
            "head",
            (0, 0, 1610),
            (0, 5, 1680),
            (92, 96),
            (0.8, 1, 0.83),
            (1, 0, 0),
            (SKIN, HAIR),
            _t(hc + (0, 0, 25)),
            _t(hair_n),
        ),
        Part("nose", "head", (0, -82, 1652), (0, -98, 1628), (12, 9)),
    ]
    for s, sx in SIDES:
        sh, el, wr = P[f"shoulder_{s}"], P[f"elbow_{s}"], P[f"wrist_{s}"]
        d = (el - sh) / np.linalg.norm(el - sh)
        parts += [
            Part(
                f"upperarm_{s}",
                f"upperarm_{s}",
                _t(sh),
                _t(el),
                (46, 39),
                materials=(SHIRT, SKIN),
                split_point_mm=_t(sh + 0.45 * (el - sh)),
                split_normal=_t(d),
            ),
            Part(f"forearm_{s}", f"forearm_{s}", _t(el), _t(wr), (40, 29)),
            Part(f"hand_{s}", f"hand_{s}", _t(wr + 30 * d), _t(wr + 150 * d), (40, 33), (0.4, 1, 1), (1, 0, 0)),
            Part(
                f"thigh_{s}",
                f"thigh_{s}",
                _t(P[f"hip_{s}"]),
                _t(P[f"knee_{s}"]),
                (75, 55),
                materials=(TROUSERS, TROUSERS),
            ),
            Part(
                f"shin_{s}",
                f"shin_{s}",
                _t(P[f"knee_{s}"]),
                _t(P[f"ankle_{s}"]),
                (52, 34),
                materials=(TROUSERS, TROUSERS),
            ),
            Part(
                f"foot_{s}",
                f"foot_{s}",
                (95 * sx, 55, 25),
                (95 * sx, -165, 22),
                (40, 33),
                (0.62, 1, 1),
                (0, 0, 1),
                (SHOES, SHOES),
            ),
        ]
    return tuple(parts)


DEFAULT_BLENDS: tuple[Blend, ...] = (
    Blend("pelvis", "abdomen", "lumbar", 45.0, 220.0),
    Blend("abdomen", "chest", "thorax", 45.0, 240.0),
    Blend("chest", "neck", "neck", 30.0, 130.0),
    Blend("neck", "head", "atlas", 25.0, 130.0),
    Blend("head", "nose", "nose", 12.0, 60.0),
    *(
        b
        for s, _ in SIDES
        for b in (
            Blend("chest", f"upperarm_{s}", f"shoulder_{s}", 40.0, 150.0),
            Blend(f"upperarm_{s}", f"forearm_{s}", f"elbow_{s}", 20.0, 90.0),
            Blend(f"forearm_{s}", f"hand_{s}", f"wrist_{s}", 15.0, 70.0),
            Blend("pelvis", f"thigh_{s}", f"hip_{s}", 40.0, 200.0),
            Blend(f"thigh_{s}", f"shin_{s}", f"knee_{s}", 30.0, 110.0),
            Blend(f"shin_{s}", f"foot_{s}", f"ankle_{s}", 30.0, 110.0),
        )
    ),
)


def rotation(axis: str, angle: float) -> np.ndarray:
    """Rotation matrix about the rest frame's x, y or z axis by ``angle`` [rad] (right-handed)."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    if axis == "z":
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    raise InputError(f"rotation axis must be 'x', 'y' or 'z', got {axis!r}")


@dataclass(frozen=True, eq=False)
class HumanBody:
    """The rest body: a 1.75 m person scaled to ``height_mm``; ``girth`` scales the part radii.

    ``parts`` / ``blends`` default to :func:`default_parts` / :data:`DEFAULT_BLENDS` (for 1.75 m, scaled).
    ``margin_mm``: candidate margin of the ray casting; ``min_step_mm``: smallest marching step (a sliver
    thinner than this along a grazing ray may be skipped).
    """

    height_mm: float = 1750.0
    girth: float = 1.0
    margin_mm: float = 180.0
    min_step_mm: float = 0.1
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        for name, lo, hi in (
            ("height_mm", 500.0, 2500.0),
            ("girth", 0.6, 1.6),
            ("margin_mm", 10.0, 1000.0),
            ("min_step_mm", 1e-3, 5.0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"HumanBody.{name} must be a number in [{lo}, {hi}], got {v!r}")
        f = self.height_mm / 1750.0
        joints = {k: (b, p * f) for k, (b, p) in _rest_joints().items()}
        parts = default_parts(_rest_joints())
        parts = tuple(
            Part(
                p.name,
                p.bone,
                _t(np.asarray(p.a_mm) * f),
                _t(np.asarray(p.b_mm) * f),
                _t(np.asarray(p.radii_mm) * f * self.girth),
                p.scale,
                p.flat_axis,
                p.materials,
                _t(np.asarray(p.split_point_mm) * f),
                p.split_normal,
            )
            for p in parts
        )
        blends = tuple(Blend(b.a, b.b, b.joint, b.k_mm * f, b.rho_mm * f) for b in DEFAULT_BLENDS)
        self._cache.update(joints=joints, parts=parts, blends=blends)
        self._cache["static"] = _static_tables(joints, parts, blends)

    # --- description ---------------------------------------------------------------------------
    @property
    def joints(self) -> dict:
        """Joint name → (bone, rest position (3,) [mm])."""
        return self._cache["joints"]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.joints)

    @property
    def parts(self) -> tuple[Part, ...]:
        return self._cache["parts"]

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    @property
    def blends(self) -> tuple[Blend, ...]:
        return self._cache["blends"]

    @property
    def root_parts(self) -> tuple[str, ...]:
        """Parts that no blend makes a child (joined by a hard union before the blends are folded in)."""
        return tuple(self.part_names[i] for i in self._cache["static"]["roots"])

    def to_dict(self) -> dict:
        return {
            "height_mm": self.height_mm,
            "girth": self.girth,
            "margin_mm": self.margin_mm,
            "min_step_mm": self.min_step_mm,
            "bones": [{"name": n, "parent": p, "joint": j} for n, p, j in BONES],
            "joints": {k: {"bone": b, "rest_mm": p.tolist()} for k, (b, p) in self.joints.items()},
            "parts": [
                {**{k: getattr(p, k) for k in p.__dataclass_fields__}, "materials": [MATERIALS[m] for m in p.materials]}
                for p in self.parts
            ],
            "blends": [dict(b.__dict__) for b in self.blends],
            "materials": list(MATERIALS),
        }

    # --- posing --------------------------------------------------------------------------------
    def rest_pose(self) -> BodyPose:
        return self.pose({}, np.eye(3), self.joints["pelvis"][1])

    def pose(self, rotations: dict, root_rotation=None, root_position_mm=None) -> BodyPose:
        """Forward kinematics: ``rotations`` bone name → 3×3 rotation relative to its parent (rest axes;
        missing bones keep their rest orientation); ``root_rotation`` turns the whole body about the
        pelvis joint, placed at ``root_position_mm`` (world)."""
        unknown = set(rotations) - set(BONE_NAMES)
        if unknown:
            raise InputError(f"pose: unknown bone(s) {sorted(unknown)}; bones: {', '.join(BONE_NAMES)}")
        Rr = np.eye(3) if root_rotation is None else np.asarray(root_rotation, float).reshape(3, 3)
        if not np.allclose(Rr @ Rr.T, np.eye(3), atol=1e-9) or np.linalg.det(Rr) < 0:
            raise InputError("pose: root_rotation is not a proper rotation")
        root = self.joints["pelvis"][1] if root_position_mm is None else np.asarray(root_position_mm, float).reshape(3)
        if not np.isfinite(root).all():
            raise InputError("pose: root_position_mm must be finite")
        R = np.empty((len(BONES), 3, 3))
        o = np.empty((len(BONES), 3))
        for i, (name, parent, joint) in enumerate(BONES):
            Q = np.asarray(rotations.get(name, np.eye(3)), float).reshape(3, 3)
            if not np.allclose(Q @ Q.T, np.eye(3), atol=1e-9) or np.linalg.det(Q) < 0:
                raise InputError(f"pose: rotation of bone {name!r} is not a proper rotation")
            j = self.joints[joint][1]
            if parent is None:
                R[i] = Rr @ Q
                o[i] = root
            else:
                p = BONE_INDEX[parent]
                R[i] = R[p] @ Q
                o[i] = o[p] + R[p] @ (j - self.joints[BONES[p][2]][1])
        return BodyPose(self, R, o)


def _static_tables(joints, parts, blends) -> dict:
    names = [p.name for p in parts]
    static = []
    for p in parts:
        a, b = np.asarray(p.a_mm, float), np.asarray(p.b_mm, float)
        ax = b - a
        L = float(np.linalg.norm(ax))
        e3 = ax / L if L > 0 else np.array([0.0, 0.0, 1.0])
        e1 = np.asarray(p.flat_axis, float)
        e1 = e1 - (e1 @ e3) * e3
        if np.linalg.norm(e1) < 1e-9:
            raise InputError(f"body part {p.name!r}: flat_axis is parallel to its axis")
        e1 /= np.linalg.norm(e1)
        E = np.column_stack([e1, np.cross(e3, e1), e3])
        s = np.asarray(p.scale, float)
        if (s <= 0).any():
            raise InputError(f"body part {p.name!r}: scale must be > 0")
        ra, rb = p.radii_mm
        h = L / s[2]
        if h > 0 and not h > abs(ra - rb):
            raise InputError(f"body part {p.name!r}: cone too short for its radii")
        cb = (ra - rb) / h if h > 0 else 0.0
        static.append(
            dict(
                E=E,
                s=s,
                a=a,
                h=h,
                ra=ra,
                rb=rb,
                cb=cb,
                ca=math.sqrt(1 - cb * cb),
                bound=float(s.max() * (h / 2 + max(ra, rb))),
                mid=a + E @ (s * np.array([0.0, 0.0, h / 2])),
                bone=BONE_INDEX[p.bone],
                n=np.asarray(p.split_normal, float) / np.linalg.norm(p.split_normal),
            )
        )
    bl = []
    for b in blends:
        if b.a not in names or b.b not in names or b.joint not in joints:
            raise InputError(f"body blend {b}: unknown part or joint")
        if not (0 < b.k_mm < b.rho_mm):
            raise InputError(f"body blend {b}: need 0 < k_mm < rho_mm")
        bl.append((names.index(b.a), names.index(b.b), b.joint, b.k_mm, b.rho_mm))
    children = [c for _, c, *_ in bl]
    if len(set(children)) != len(children):
        raise InputError("body blends: a part may be the child of one blend only")
    roots = [i for i in range(len(parts)) if i not in children]
    seen = set(roots)
    for a, c, *_ in bl:  # parents first: the fold adds a child to a union that holds its parent
        if a not in seen:
            raise InputError(f"body blends: parent {names[a]!r} is blended in after its child {names[c]!r}")
        seen.add(c)
    kmax = max((k for *_, k, _ in bl), default=0.0)
    return {"parts": static, "blends": bl, "roots": roots, "kmax": kmax}


@dataclass(frozen=True, eq=False)
class BodyPose:
    """A posed body: bone rotations ``R`` (n_bones, 3, 3) and origins ``o`` (n_bones, 3) [mm] in the world."""

    body: HumanBody
    R: np.ndarray
    o: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        st = self.body._cache["static"]
        if len(st["parts"]) > K.MAX_PRIMS // 2:
            raise InputError(f"a body may have at most {K.MAX_PRIMS // 2} parts")
        prim = np.zeros((len(st["parts"]), K.N_P))
        o0 = np.array([self.body.joints[j][1] for _, _, j in BONES])
        for i, (sp, p) in enumerate(zip(st["parts"], self.body.parts)):
            k = sp["bone"]
            Rk, ok = self.R[k], self.o[k]
            RT = Rk.T
            t = o0[k] - RT @ ok  # world → rest of the bone
            Ainv = np.diag(1.0 / sp["s"]) @ sp["E"].T  # rest → canonical (about a)
            A = Ainv @ RT
            prim[i, K.P_A : K.P_A + 9] = A.ravel()
            prim[i, K.P_B : K.P_B + 3] = Ainv @ (t - sp["a"])
            prim[i, K.P_SMIN] = sp["s"].min()
            prim[i, K.P_LEN] = sp["h"]
            prim[i, K.P_RA], prim[i, K.P_RB] = sp["ra"], sp["rb"]
            prim[i, K.P_CB], prim[i, K.P_CA] = sp["cb"], sp["ca"]
            prim[i, K.P_BC : K.P_BC + 3] = ok + Rk @ (sp["mid"] - o0[k])
            prim[i, K.P_BR] = sp["bound"]
            prim[i, K.P_RT : K.P_RT + 9] = RT.ravel()
            prim[i, K.P_T : K.P_T + 3] = t
            prim[i, K.P_MLO], prim[i, K.P_MHI] = p.materials
            prim[i, K.P_SP : K.P_SP + 3] = p.split_point_mm
            prim[i, K.P_SN : K.P_SN + 3] = sp["n"]
            prim[i, K.P_BONE] = k
            prim[i, K.P_ROOT] = 1.0 if i in st["roots"] else 0.0
        blend = np.zeros((len(st["blends"]), K.N_B))
        jw = self.joint_positions()
        for j, (a, b, joint, kk, rho) in enumerate(st["blends"]):
            blend[j] = (a, b, *jw[joint], kk, 1.0 / rho**2, rho, 0.385 * kk / rho)
        geo = np.array([1.0, self.body.margin_mm - 2.5 * st["kmax"], self.body.margin_mm, self.body.min_step_mm])
        if geo[K.G_CAP] < 10.0:
            raise InputError("HumanBody.margin_mm must exceed 2.5 × the largest blend radius + 10 mm")
        for a in (prim, blend, geo):
            a.setflags(write=False)
        self._cache.update(prim=prim, blend=blend, geo=geo)

    @property
    def prim(self) -> np.ndarray:
        return self._cache["prim"]

    @property
    def blend(self) -> np.ndarray:
        return self._cache["blend"]

    @property
    def geo(self) -> np.ndarray:
        return self._cache["geo"]

    def joint_positions(self) -> dict[str, np.ndarray]:
        """Joint name → world position (3,) [mm] (joint centres and the head/hand/foot/bust points)."""
        out = {}
        for name, (bone, p) in self.body.joints.items():
            k = BONE_INDEX[bone]
            o0 = self.body.joints[BONES[k][2]][1]
            out[name] = self.o[k] + self.R[k] @ (p - o0)
        return out

    def to_world(self, material_mm, parts) -> np.ndarray:
        """World positions (n, 3) of material points (n, 3) rigidly attached to the bones of ``parts`` (n,)."""
        m = _points(material_mm, "material_mm")
        parts = np.asarray(parts, dtype=np.int64).reshape(-1)
        if len(parts) != len(m) or parts.min(initial=0) < 0 or parts.max(initial=0) >= len(self.body.parts):
            raise InputError("to_world: parts must hold one valid part index per point")
        bones = np.array([BONE_INDEX[self.body.parts[i].bone] for i in range(len(self.body.parts))])[parts]
        o0 = np.array([self.body.joints[j][1] for _, _, j in BONES])
        return self.o[bones] + np.einsum("nij,nj->ni", self.R[bones], m - o0[bones])

    # --- geometry --------------------------------------------------------------------------------
    def implicit(self, points) -> np.ndarray:
        """F (n,) [mm] at world points (negative inside; a lower bound of the distance outside)."""
        return K.field_many(self.prim, self.blend, _points(points, "points"))

    def part_distances(self, points) -> np.ndarray:
        """(n, n_parts) the parts' distance bounds d_i at world points."""
        return K.part_distances_many(self.prim, _points(points, "points"))

    def normals(self, points) -> np.ndarray:
        return K.normals_many(self.prim, self.blend, _points(points, "points"))

    def material_points(self, points):
        """(material (n, 3) [mm, rest frame], dominant part (n,), its weight (n,)) of surface points (weight 1:
        the point is rigidly attached to that part's bone; less in a joint's blend zone)."""
        return K.material_many(self.prim, self.blend, _points(points, "points"))

    def part_weights(self, points):
        """(F (n,), weights (n, n_parts)) of the parts in the skin at world points (see body_kernels)."""
        return K.weights_many(self.prim, self.blend, _points(points, "points"))

    def intersect(self, origins, directions, tmin: float = 0.0, tmax: float = 1e9, any_hit: bool = False):
        """Ray casting: (t (n,) [mm], hit (n,)); t exact to 1e-7 mm (not refined with ``any_hit``)."""
        o = _points(origins, "origins")
        d = _points(directions, "directions")
        if len(o) == 1 and len(d) > 1:
            o = np.repeat(o, len(d), axis=0)
        if len(o) != len(d):
            raise InputError("intersect: origins and directions differ in length")
        n = np.linalg.norm(d, axis=1)
        if (n < 1e-12).any():
            raise InputError("intersect: zero-length direction")
        t = K.intersect_many(
            self.prim,
            self.blend,
            self.geo,
            o,
            np.ascontiguousarray(d / n[:, None]),
            float(tmin),
            float(tmax),
            1e-7,
            bool(any_hit),
        )
        hit = t >= 0
        return np.where(hit, t, 0.0), hit

    def unblocked(self, points, centre_mm, eps_mm: float = 0.01, normals=None) -> np.ndarray:
        """True where the segment from each surface point (pushed ``eps_mm`` along its normal) to ``centre_mm``
        does not meet the body (a point buried inside another part is blocked)."""
        pts = _points(points, "points")
        nrm = self.normals(pts) if normals is None else _points(normals, "normals")
        c = np.asarray(centre_mm, float).reshape(3)
        return K.unblocked_many(self.prim, self.blend, self.geo, pts, nrm, c, float(eps_mm))

    def project_to_surface(self, points, iterations: int = 30) -> np.ndarray:
        """Newton steps X ← X − F ∇F / |∇F|² from points near the surface (within a few mm) onto F = 0."""
        x = _points(points, "points").copy()
        for _ in range(int(iterations)):
            f = self.implicit(x)
            if np.abs(f).max() < 1e-9:
                break
            e = 1e-5
            g = np.stack([(self.implicit(x + e * u) - self.implicit(x - e * u)) / (2 * e) for u in np.eye(3)], axis=1)
            x -= (f / np.maximum(np.einsum("ij,ij->i", g, g), 1e-12))[:, None] * g
        return x

    def mesh(self, spacing_mm: float = 8.0):
        """Triangle mesh of the skin (marching cubes of F): (vertices (n, 3) [mm], faces (m, 3))."""
        from skimage.measure import marching_cubes

        prim = self.prim
        lo = (prim[:, K.P_BC : K.P_BC + 3] - prim[:, [K.P_BR]]).min(axis=0) - 2 * spacing_mm
        hi = (prim[:, K.P_BC : K.P_BC + 3] + prim[:, [K.P_BR]]).max(axis=0) + 2 * spacing_mm
        axes = [np.arange(a, b + spacing_mm, spacing_mm) for a, b in zip(lo, hi)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        f = self.implicit(g).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
        v, faces, _, _ = marching_cubes(f, 0.0, spacing=(spacing_mm,) * 3)
        return v + lo, faces


def _points(a, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape (n, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name}: contains non-finite values")
    return arr
