"""Export of key-point trajectories for the motion-capture ecosystem: TRC (OpenSim, Pose2Sim), C3D, Parquet.

The input is the long key-point table of :func:`dapuzzo_nb.tracking.keypoints.track_keypoints` (``keypoint,
frame, X, Y, Z, status`` …); rows with a non-zero status (key-point not defined or lost) are missing
markers: empty cells in TRC, residual −1 in C3D, NaN in Parquet.

- TRC (anchors.md §6): tab-separated text, header ``PathFileType 4 (X/Y/Z) <name>``, then ``DataRate
  CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames`` and their values, then
  ``Frame# Time`` and the marker names (each over three columns), then ``X1 Y1 Z1 …``. ``Frame#`` is the
  session frame number + 1 (TRC counts from 1), ``Time`` = session frame / frame rate. OpenSim expects Y up:
  ``y_up=True`` writes (X, Z, −Y) of our Z-up object frame (a rotation of −90° about X) and
  :func:`read_trc` with ``y_up=True`` turns it back.
- C3D (the ``c3d`` package): POINT rate = frame rate, POINT:UNITS, labels = marker names, first frame = the
  session frame + 1 (C3D counts from 1), float storage; residual 0 for a tracked marker, −1 for a missing one.
- Parquet: the long table itself (velocities and accelerations as columns) with the ``dapuzzo_nb`` metadata
  (key-point set name, connections, units, frame rate).

Every writer writes a temporary file in the target folder and renames it (nothing half-written).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError

from . import table as T

__all__ = [
    "MarkerData",
    "marker_data",
    "write_trc",
    "read_trc",
    "write_c3d",
    "read_c3d",
    "write_keypoints_parquet",
    "read_keypoints_parquet",
    "write_keypoints",
    "EXPORT_FORMATS",
]

EXPORT_FORMATS = (".trc", ".c3d", ".parquet")


class MarkerData:
    """Key-point trajectories as arrays: ``frames`` (T,) session frame numbers, ``names`` (M,), ``xyz``
    (T, M, 3) with NaN for missing markers, ``frame_rate_hz``, ``units``."""

    def __init__(self, frames, names, xyz, frame_rate_hz, units="mm"):
        self.frames = np.asarray(frames, np.int64)
        self.names = [str(n) for n in names]
        self.xyz = np.asarray(xyz, float)
        self.frame_rate_hz = _rate(frame_rate_hz)
        self.units = str(units)
        if self.xyz.shape != (len(self.frames), len(self.names), 3):
            raise InputError(
                f"marker data: xyz must be ({len(self.frames)}, {len(self.names)}, 3), got {self.xyz.shape}"
            )
        if len(set(self.names)) != len(self.names):
            raise InputError("marker data: marker names must be unique")
        for n in self.names:
            if not n or any(c in n for c in "\t\n\r"):
                raise InputError(f"marker data: marker name {n!r} is empty or holds a tab/newline")

    @property
    def time_s(self) -> np.ndarray:
        return self.frames / self.frame_rate_hz


def _rate(frame_rate_hz) -> float:
    if frame_rate_hz is None:
        raise InputError("a frame rate is needed for TRC/C3D (the trajectory table has none): give frame_rate_hz")
    try:
        f = float(frame_rate_hz)
    except (TypeError, ValueError):
        raise InputError(f"frame rate must be a number, got {frame_rate_hz!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise InputError(f"frame rate must be > 0, got {frame_rate_hz!r}")
    return f


def marker_data(keypoints: pd.DataFrame, frame_rate_hz, units: str = "mm", names=None) -> MarkerData:
    """The long key-point table as :class:`MarkerData` (frames: the table's full frame range)."""
    need = ["keypoint", "frame", *T.XYZ]
    miss = [c for c in need if c not in keypoints.columns]
    if miss:
        raise InputError(f"key-point table lacks column(s) {', '.join(miss)}")
    if len(keypoints) == 0:
        raise InputError("key-point table is empty")
    kp = keypoints
    if "status" in kp.columns:
        kp = kp[kp["status"].to_numpy() == S.OK]
    names = list(dict.fromkeys(keypoints["keypoint"].astype(str))) if names is None else [str(n) for n in names]
    f = keypoints["frame"].to_numpy(np.int64)
    frames = np.arange(f.min(), f.max() + 1)
    xyz = np.full((len(frames), len(names), 3), np.nan)
    col = {n: i for i, n in enumerate(names)}
    ki = kp["keypoint"].astype(str).map(col)
    ok = ki.notna().to_numpy()
    xyz[kp["frame"].to_numpy(np.int64)[ok] - frames[0], ki.to_numpy()[ok].astype(int)] = kp[list(T.XYZ)].to_numpy(
        float
    )[ok]
    return MarkerData(frames, names, xyz, frame_rate_hz, units)


def _atomic(path, write, mode="w"):
    p = Path(path)
    if not p.parent.is_dir():
        raise InputError(f"{p}: the output folder does not exist")
    from dapuzzo_nb.fileio import atomic_write

    with atomic_write(p, "wb" if mode != "w" else "w") as fh:
        write(fh)
    return p


def _to_y_up(xyz):
    return np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], axis=-1)


def _from_y_up(xyz):
    return np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)


def write_trc(path, data: MarkerData, *, y_up: bool = False, precision: int = 5) -> Path:
    """Write an OpenSim TRC file (module docstring)."""
    xyz = _to_y_up(data.xyz) if y_up else data.xyz
    n_t, n_m = len(data.frames), len(data.names)
    rate = data.frame_rate_hz

    def write(fh):
        fh.write(f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}\n")
        fh.write(
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        )
        fh.write(f"{rate:g}\t{rate:g}\t{n_t}\t{n_m}\t{data.units}\t{rate:g}\t{int(data.frames[0]) + 1}\t{n_t}\n")
        fh.write("Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in data.names).rstrip("\t") + "\n")
        fh.write("\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n_m)) + "\n")
        fh.write("\n")
        for t in range(n_t):
            cells = [str(int(data.frames[t]) + 1), f"{data.frames[t] / rate:.6f}"]
            for m in range(n_m):
                p = xyz[t, m]
                cells += ["", "", ""] if not np.isfinite(p).all() else [f"{v:.{precision}f}" for v in p]
            fh.write("\t".join(cells) + "\n")

    return _atomic(path, write)


def read_trc(path, *, y_up: bool = False) -> MarkerData:
    """Read a TRC file (as written by :func:`write_trc`, or by other tools with the same layout)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: TRC file not found")
    lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{p}: not a TRC file (no PathFileType header)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    meta = dict(zip(keys, vals))
    try:
        rate = float(meta["DataRate"])
        n_m = int(meta["NumMarkers"])
        units = meta.get("Units", "mm")
    except (KeyError, ValueError) as e:
        raise InputError(f"{p}: bad TRC header line 3 ({e})") from None
    names = [c for c in lines[3].split("\t")[2:] if c.strip()]
    if len(names) != n_m:
        raise InputError(f"{p}: {len(names)} marker names for NumMarkers {n_m}")
    frames, rows = [], []
    for ln in lines[5:]:
        if not ln.strip():
            continue
        cells = ln.split("\t")
        cells += [""] * (2 + 3 * n_m - len(cells))
        frames.append(int(float(cells[0])) - 1)
        rows.append([float(c) if c.strip() else np.nan for c in cells[2 : 2 + 3 * n_m]])
    xyz = np.asarray(rows, float).reshape(len(rows), n_m, 3)
    return MarkerData(frames, names, _from_y_up(xyz) if y_up else xyz, rate, units)


def write_c3d(path, data: MarkerData) -> Path:
    """Write a C3D file with the ``c3d`` package (module docstring)."""
    import c3d

    w = c3d.Writer(point_rate=float(data.frame_rate_hz), point_units=f"{data.units:<4}"[:4])
    w.set_point_labels(data.names)
    w.set_start_frame(int(data.frames[0]) + 1)  # C3D counts frames from 1
    frames = []
    empty = np.empty((0, 0), np.float32)
    for t in range(len(data.frames)):
        p = np.zeros((len(data.names), 5), np.float32)
        ok = np.isfinite(data.xyz[t]).all(axis=1)
        p[ok, :3] = data.xyz[t, ok]
        p[~ok, 3] = -1.0
        frames.append((p, empty))
    w.add_frames(frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found": there is none
        return _atomic(path, w.write, mode="b")


def read_c3d(path) -> MarkerData:
    """Read the markers of a C3D file (residual < 0: missing → NaN)."""
    import c3d

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: C3D file not found")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            with open(p, "rb") as fh:
                r = c3d.Reader(fh)
                names = [str(n).strip() for n in r.point_labels]
                units = r.get("POINT:UNITS").string_value.strip() if r.get("POINT:UNITS") is not None else "mm"
                rate = float(r.point_rate)
                frames, xyz = [], []
                for i, pts, _ in r.read_frames():
                    q = np.asarray(pts[:, :3], float).copy()
                    q[pts[:, 3] < 0] = np.nan
                    frames.append(int(i) - 1)
                    xyz.append(q)
        except (ValueError, OSError, AssertionError, KeyError, IndexError) as e:
            raise InputError(f"{p}: not a readable C3D file ({e})") from None
    return MarkerData(frames, names, np.asarray(xyz), rate, units)


def write_keypoints_parquet(path, keypoints: pd.DataFrame, metadata: dict | None = None) -> Path:
    """The long key-point table as Parquet with the ``dapuzzo_nb`` metadata (module docstring)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tbl = pa.Table.from_pandas(keypoints.reset_index(drop=True), preserve_index=False)
    md = dict(tbl.schema.metadata or {})
    md.update(T.metadata_bytes({"kind": "keypoints", **(metadata or {})}))
    tbl = tbl.replace_schema_metadata(md)
    return _atomic(path, lambda fh: pq.write_table(tbl, fh), mode="b")


def read_keypoints_parquet(path) -> tuple[pd.DataFrame, dict]:
    """(key-point table, metadata) of a file written by :func:`write_keypoints_parquet`."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: key-point Parquet file not found")
    try:
        df = pd.read_parquet(p)
    except Exception as e:  # pyarrow raises several types for corrupt files
        raise InputError(f"{p}: not a readable Parquet file ({e})") from None
    return df, T.read_metadata(p)


def write_keypoints(path, keypoints: pd.DataFrame, *, frame_rate_hz=None, units="mm", keypoint_set=None, y_up=False):
    """Write ``keypoints`` by the suffix of ``path``: .trc, .c3d or .parquet."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise InputError(f"{p}: unknown key-point format {suffix!r} (use {', '.join(EXPORT_FORMATS)})")
    if suffix == ".parquet":
        meta = {"units": units, "frame_rate_hz": frame_rate_hz}
        if keypoint_set is not None:
            meta.update(keypoint_set=keypoint_set.name, connections=[list(c) for c in keypoint_set.connections])
        return write_keypoints_parquet(p, keypoints, meta)
    names = keypoint_set.names if keypoint_set is not None else None
    if names is not None:
        present = set(keypoints["keypoint"].astype(str))
        names = [n for n in names if n in present]
    data = marker_data(keypoints, frame_rate_hz, units, names)
    return write_trc(p, data, y_up=y_up) if suffix == ".trc" else write_c3d(p, data)
