"""Key-points tracked in the vector field of trajectories (thesis 7.3, fig. 7.14–7.16, section 7.7.4).

A key-point is a cube of edge *size* (table length units) placed at any frame — at a position or over a
tracked point. Its position at the next frame is its current position plus the mean displacement to that
frame of the trajectories inside the cube (those tracked at both frames); it stops when no trajectory is
inside (status ``KEYPOINT_EMPTY`` at the frame it could not reach, ``KEYPOINT_NOT_DEFINED`` beyond).
Tracking runs forward and backward in time from the frame where the key-point is placed. A key-point
lost by occlusion can be defined again later (thesis 7.7.4): a set may hold several definitions with the
same name; at every frame the definition placed nearest in time that reaches it wins.

Key-point sets (names, definitions, display-only connections) are saved and loaded as JSON
(:class:`KeyPointSet`); the thesis's two sets — *walking* (fig. 7.25) and *baseball* (fig. 7.26) — ship as
named templates (:func:`template`, files ``dapuzzo_nb/data/keypoint_sets/*.json``) with names and
connections, to be placed on a sequence.

Output: a long table ``keypoint, point_id (the key-point's index in the set), frame, X, Y, Z, status,
n_inside, definition`` plus the velocity and acceleration columns of :mod:`.kinematics`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError

from . import table as T
from .kinematics import add_kinematics

__all__ = [
    "KeyPoint",
    "KeyPointSet",
    "TEMPLATE_NAMES",
    "template",
    "TrajectoryField",
    "track_keypoints",
    "keypoint_accuracy",
]

TEMPLATE_NAMES = ("walking", "baseball")
KEYPOINT_COLUMNS = ["keypoint", "point_id", "frame", "X", "Y", "Z", "status", "n_inside", "definition"]


def _num(name, v, *, positive=False):
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or (positive and f <= 0):
        raise InputError(f"{name} must be {'> 0' if positive else 'finite'}, got {v!r}")
    return f


@dataclass(frozen=True)
class KeyPoint:
    """One key-point definition: ``name``, the ``frame`` where it is placed, its cube edge ``size`` and either
    ``position`` (X, Y, Z) or ``point_id`` (placed over that tracked point at ``frame``). Unplaced (template)
    key-points have neither."""

    name: str
    frame: int | None = None
    position: tuple[float, float, float] | None = None
    point_id: int | None = None
    size: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"key-point name must be a non-empty string, got {self.name!r}")
        if self.frame is not None:
            f = _num(f"key-point {self.name!r}: frame", self.frame)
            if f != int(f):
                raise InputError(f"key-point {self.name!r}: frame must be an integer, got {self.frame!r}")
            object.__setattr__(self, "frame", int(f))
        if self.position is not None:
            p = tuple(_num(f"key-point {self.name!r}: position", x) for x in np.asarray(self.position).ravel())
            if len(p) != 3:
                raise InputError(f"key-point {self.name!r}: position needs 3 numbers, got {self.position!r}")
            object.__setattr__(self, "position", p)
        if self.point_id is not None:
            object.__setattr__(self, "point_id", int(self.point_id))
        if self.size is not None:
            object.__setattr__(self, "size", _num(f"key-point {self.name!r}: size", self.size, positive=True))

    @property
    def placed(self) -> bool:
        return self.frame is not None and (self.position is not None or self.point_id is not None)

    def to_dict(self) -> dict:
        d = {"name": self.name, "frame": self.frame, "size": self.size}
        if self.position is not None:
            d["position"] = list(self.position)
        if self.point_id is not None:
            d["point_id"] = self.point_id
        return d


@dataclass(frozen=True)
class KeyPointSet:
    """Named key-points with display connections (pairs of names), saved as JSON.

    ``size``: default cube edge for definitions without one; ``units``: length unit of positions and sizes.
    """

    name: str
    keypoints: tuple[KeyPoint, ...] = ()
    connections: tuple[tuple[str, str], ...] = ()
    size: float | None = None
    units: str = "mm"
    description: str = ""

    def __post_init__(self):
        kps = tuple(k if isinstance(k, KeyPoint) else KeyPoint(**k) for k in self.keypoints)
        object.__setattr__(self, "keypoints", kps)
        names = self.names
        conns = []
        for c in self.connections:
            if len(c) != 2:
                raise InputError(f"key-point set {self.name!r}: a connection needs two names, got {c!r}")
            a, b = str(c[0]), str(c[1])
            for x in (a, b):
                if x not in names:
                    raise InputError(f"key-point set {self.name!r}: connection {a}-{b} names unknown key-point {x!r}")
            conns.append((a, b))
        object.__setattr__(self, "connections", tuple(conns))
        if self.size is not None:
            object.__setattr__(self, "size", _num(f"key-point set {self.name!r}: size", self.size, positive=True))

    @property
    def names(self) -> list[str]:
        """Key-point names in first-definition order (the marker order of the exports)."""
        seen: dict[str, None] = {}
        for k in self.keypoints:
            seen.setdefault(k.name, None)
        return list(seen)

    def size_of(self, kp: KeyPoint) -> float:
        s = kp.size if kp.size is not None else self.size
        if s is None:
            raise InputError(f"key-point {kp.name!r} has no cube size (and the set {self.name!r} no default size)")
        return s

    def with_keypoint(self, kp: KeyPoint, replace_existing: bool = True) -> KeyPointSet:
        """A copy with ``kp`` added; with ``replace_existing`` the unplaced or same-frame definitions of that name
        are replaced (a template entry becomes the placed key-point)."""
        keep = []
        for k in self.keypoints:
            if replace_existing and k.name == kp.name and (not k.placed or k.frame == kp.frame):
                continue
            keep.append(k)
        # keep the template order of names
        order = self.names
        if kp.name not in order:
            order.append(kp.name)
        keep.append(kp)
        keep.sort(key=lambda k: order.index(k.name))
        return replace(self, keypoints=tuple(keep))

    def without(self, name: str) -> KeyPointSet:
        return replace(
            self,
            keypoints=tuple(k for k in self.keypoints if k.name != name),
            connections=tuple(c for c in self.connections if name not in c),
        )

    def with_connection(self, a: str, b: str) -> KeyPointSet:
        if (a, b) in self.connections or (b, a) in self.connections:
            return self
        return replace(self, connections=(*self.connections, (a, b)))

    def placed(self) -> KeyPointSet:
        """Only the placed definitions (connections between placed names)."""
        kps = tuple(k for k in self.keypoints if k.placed)
        names = {k.name for k in kps}
        return replace(self, keypoints=kps, connections=tuple(c for c in self.connections if set(c) <= names))

    # --- JSON -----------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "units": self.units,
            "size": self.size,
            "keypoints": [k.to_dict() for k in self.keypoints],
            "connections": [list(c) for c in self.connections],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, d: dict, source: str = "key-point set") -> KeyPointSet:
        if not isinstance(d, dict):
            raise InputError(f"{source}: expected a JSON object with 'keypoints'")
        unknown = set(d) - {"name", "description", "units", "size", "keypoints", "connections"}
        if unknown:
            raise InputError(f"{source}: unknown field(s) {', '.join(sorted(unknown))}")
        kps = d.get("keypoints")
        if not isinstance(kps, list) or not kps:
            raise InputError(f"{source}: 'keypoints' must be a non-empty list")
        out = []
        for i, k in enumerate(kps):
            if not isinstance(k, dict):
                raise InputError(f"{source}: keypoints[{i}] must be an object")
            bad = set(k) - {"name", "frame", "position", "point_id", "size"}
            if bad:
                raise InputError(f"{source}: keypoints[{i}] has unknown field(s) {', '.join(sorted(bad))}")
            try:
                out.append(KeyPoint(**k))
            except InputError as e:
                raise InputError(f"{source}: {e}") from None
        try:
            return cls(
                name=str(d.get("name", "keypoints")),
                keypoints=tuple(out),
                connections=tuple(tuple(c) for c in d.get("connections", [])),
                size=d.get("size"),
                units=str(d.get("units", "mm")),
                description=str(d.get("description", "")),
            )
        except InputError as e:
            raise InputError(f"{source}: {e}") from None
        except TypeError as e:
            raise InputError(f"{source}: bad connections ({e})") from None

    @classmethod
    def from_json(cls, text: str, source: str = "key-point set") -> KeyPointSet:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"{source}: not valid JSON ({e})") from None
        return cls.from_dict(d, source)

    @classmethod
    def load(cls, path) -> KeyPointSet:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: key-point set file not found")
        return cls.from_json(p.read_text(encoding="utf-8"), str(p))

    def save(self, path) -> Path:
        """Write the JSON (temporary file, then renamed)."""
        p = Path(path)
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(self.to_json() + "\n", encoding="utf-8")
        os.replace(tmp, p)
        return p


def template(name: str) -> KeyPointSet:
    """The thesis's key-point set ``name`` ("walking": fig. 7.25; "baseball": fig. 7.26), unplaced."""
    if name not in TEMPLATE_NAMES:
        raise InputError(f"unknown key-point template {name!r}; templates: {', '.join(TEMPLATE_NAMES)}")
    text = resources.files("dapuzzo_nb").joinpath("data", "keypoint_sets", f"{name}.json").read_text("utf-8")
    return KeyPointSet.from_json(text, f"template {name}")


class TrajectoryField:
    """The tracked rows of a trajectory table indexed by frame, for key-point tracking.

    For every tracked row the row of the same trajectory at the next and the previous frame (-1: none); per
    frame a k-d tree of the positions.
    """

    def __init__(self, table: pd.DataFrame, name: str = "trajectories"):
        from scipy.spatial import cKDTree

        tab = T.validate_table(table, name=name)
        tab = T.tracked_rows(tab).reset_index(drop=True)
        if len(tab) == 0:
            raise InputError(f"{name}: no tracked rows")
        self.name = name
        self.xyz = tab[list(T.XYZ)].to_numpy(float)
        self.frame = tab["frame"].to_numpy()
        self.point_id = tab["point_id"].to_numpy()
        seg = T.segment_ids(self.point_id, self.frame)
        n = len(tab)
        self.next = np.full(n, -1, np.int64)
        self.prev = np.full(n, -1, np.int64)
        same = seg[1:] == seg[:-1]
        self.next[:-1][same] = np.arange(1, n)[same]
        self.prev[1:][same] = np.arange(n - 1)[same]
        self.frames = np.unique(self.frame)
        self._rows = {int(f): np.flatnonzero(self.frame == f) for f in self.frames}
        self._trees = {f: cKDTree(self.xyz[r]) for f, r in self._rows.items()}
        self.extent = float(np.ptp(self.xyz, axis=0).max())

    def inside(self, frame: int, centre, size: float) -> np.ndarray:
        """Rows at ``frame`` inside the cube of edge ``size`` centred at ``centre``."""
        f = int(frame)
        if f not in self._trees:
            return np.empty(0, np.int64)
        loc = self._trees[f].query_ball_point(np.asarray(centre, float), 0.5 * size, p=np.inf)
        return self._rows[f][np.asarray(loc, np.int64)]

    def nearest(self, frame: int, xyz) -> tuple[int, float]:
        """(row, distance) of the tracked point nearest to ``xyz`` at ``frame``."""
        f = int(frame)
        if f not in self._trees:
            raise InputError(f"{self.name}: no tracked point at frame {f}")
        d, j = self._trees[f].query(np.asarray(xyz, float).reshape(3))
        return int(self._rows[f][j]), float(d)

    def position_of(self, point_id: int, frame: int) -> np.ndarray:
        r = np.flatnonzero((self.point_id == point_id) & (self.frame == frame))
        if r.size == 0:
            raise InputError(f"{self.name}: point {point_id} is not tracked at frame {frame}")
        return self.xyz[r[0]].copy()

    def track(self, start_frame: int, centre, size: float, direction: int) -> list[tuple[int, np.ndarray, int]]:
        """Fig. 7.16 in one direction (+1 / −1): [(frame, position, n_inside)] from the start frame on; a last
        entry with position None marks the frame where the cube was empty."""
        link = self.next if direction > 0 else self.prev
        f, p = int(start_frame), np.asarray(centre, float)
        out = []
        while True:
            rows = self.inside(f, p, size)
            rows = rows[link[rows] >= 0]
            if rows.size == 0:
                out.append((f + direction, None, 0))
                return out
            d = (self.xyz[link[rows]] - self.xyz[rows]).mean(axis=0)
            p = p + d
            f += direction
            out.append((f, p.copy(), int(rows.size)))


def _definition_track(field_: TrajectoryField, kp: KeyPoint, size: float) -> dict[int, tuple]:
    if kp.point_id is not None:
        centre = field_.position_of(kp.point_id, kp.frame)
    else:
        centre = np.asarray(kp.position, float)
    n0 = field_.inside(kp.frame, centre, size).size
    if n0 == 0:
        raise InputError(
            f"key-point {kp.name!r} at frame {kp.frame}: no trajectory inside its cube of size {size:.4g} at "
            f"{np.round(centre, 3).tolist()} (outside every trajectory; place it on a tracked point or enlarge it)"
        )
    res = {kp.frame: (centre, n0, S.OK)}
    for direction in (1, -1):
        for f, p, n in field_.track(kp.frame, centre, size, direction):
            res[f] = (p, n, S.OK) if p is not None else (None, 0, S.KEYPOINT_EMPTY)
    return res


def track_keypoints(
    table: pd.DataFrame | TrajectoryField,
    keypoints: KeyPointSet,
    *,
    frame_rate_hz: float | None = None,
    name: str = "trajectories",
) -> pd.DataFrame:
    """Track every placed key-point of the set through the table (forward and backward); see the module docstring.

    Returns the long key-point table (:data:`KEYPOINT_COLUMNS` + kinematics), one row per key-point and frame
    of the table's frame range.
    """
    fld = table if isinstance(table, TrajectoryField) else TrajectoryField(table, name)
    if not isinstance(keypoints, KeyPointSet):
        raise InputError("keypoints must be a KeyPointSet")
    unplaced = [k.name for k in keypoints.keypoints if not k.placed]
    placed = [k for k in keypoints.keypoints if k.placed]
    if not placed:
        raise InputError(
            f"key-point set {keypoints.name!r}: no key-point is placed (each needs 'frame' and 'position' or "
            f"'point_id'); unplaced: {', '.join(unplaced[:8])}"
        )
    frames = np.arange(int(fld.frames.min()), int(fld.frames.max()) + 1)
    names = [n for n in keypoints.names if any(k.name == n for k in placed)]
    rows = []
    for idx, kname in enumerate(names):
        defs = [(i, k) for i, k in enumerate(placed) if k.name == kname]
        tracks = [(i, k, _definition_track(fld, k, keypoints.size_of(k))) for i, k in defs]
        for f in frames:
            best = None
            for i, k, tr in tracks:
                if f in tr and tr[f][2] == S.OK:
                    if best is None or abs(f - k.frame) < abs(f - best[1].frame):
                        best = (i, k, tr[f])
            if best is not None:
                i, _, (p, n, _) = best
                rows.append((kname, idx, f, *p, S.OK, n, i))
            else:
                empty = any(f in tr and tr[f][2] == S.KEYPOINT_EMPTY for _, _, tr in tracks)
                code = S.KEYPOINT_EMPTY if empty else S.KEYPOINT_NOT_DEFINED
                rows.append((kname, idx, f, np.nan, np.nan, np.nan, code, 0, -1))
    out = pd.DataFrame(rows, columns=KEYPOINT_COLUMNS)
    out["keypoint"] = out["keypoint"].astype(str)
    kin = add_kinematics(out.drop(columns=["keypoint"]), frame_rate_hz, name="key-points")
    kin.insert(0, "keypoint", np.asarray(names, dtype=object)[kin["point_id"].to_numpy()])
    return kin


def keypoint_accuracy(keypoints: pd.DataFrame, truth: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Error of key-point trajectories against truth trajectories (``keypoint, frame, X, Y, Z``).

    Returns (per frame: keypoint, frame, error [length]; per key-point: frames tracked, mean, RMS and max error,
    the error at its first and at its last tracked frame).
    """
    for nm, t in (("keypoints", keypoints), ("truth", truth)):
        miss = [c for c in ("keypoint", "frame", *T.XYZ) if c not in t.columns]
        if miss:
            raise InputError(f"keypoint_accuracy: {nm} lacks column(s) {', '.join(miss)}")
    kp = keypoints[keypoints["status"] == S.OK] if "status" in keypoints.columns else keypoints
    m = kp.merge(truth[["keypoint", "frame", *T.XYZ]], on=["keypoint", "frame"], suffixes=("", "_true"))
    err = np.linalg.norm(m[list(T.XYZ)].to_numpy(float) - m[[f"{c}_true" for c in T.XYZ]].to_numpy(float), axis=1)
    per_frame = pd.DataFrame({"keypoint": m["keypoint"].to_numpy(), "frame": m["frame"].to_numpy(), "error": err})
    rows = []
    for k, g in per_frame.groupby("keypoint", sort=False):
        e = g["error"].to_numpy()
        rows.append(
            {
                "keypoint": k,
                "frames": int(len(g)),
                "mean": float(e.mean()),
                "rms": float(np.sqrt(np.mean(e**2))),
                "max": float(e.max()),
                "error_first_frame": float(e[0]),
                "error_last_frame": float(e[-1]),
            }
        )
    return per_frame, pd.DataFrame(rows)
