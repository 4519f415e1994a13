"""The trajectory table: one row per point and frame (thesis 7.1.2, 7.4; docs/tracking.md "The trajectory table").

This module is the one definition of its columns, their units and dtypes, of the Parquet metadata and of
reading a table back (Parquet or CSV) with validation. ``dapuzzo track`` writes it; the trajectory
filters, key-points, viewers and exports read it.

Columns (3-D mode; ``<cam>`` is each camera's name in the session):

=================================  ===========  ==========================================================
column                             unit         meaning
=================================  ===========  ==========================================================
point_id                           –            trajectory id (int64), unique within the table
frame                              –            frame number of the session (int64)
X, Y, Z                            mm           forward intersection of the tracked rays (thesis 5.1.1)
sigma_X, sigma_Y, sigma_Z          mm           standard deviations from the point covariance
cov_XY, cov_XZ, cov_YZ             mm²          off-diagonal covariance
u_<cam>, v_<cam>                   px           tracked image position per camera (NaN: lost there)
status                             –            :mod:`dapuzzo_nb.status` code: 0 tracked; else why it ended
origin                             –            0 from the first cloud, 1 imported by the density refill
VX, VY, VZ                         mm/frame     velocity (central differences, one-sided at the ends)
sigma_VX, sigma_VY, sigma_VZ       mm/frame     their standard deviations (propagated from the covariances)
AX, AY, AZ                         mm/frame²    acceleration (central second differences; NaN at the ends)
sigma_AX, sigma_AY, sigma_AZ       mm/frame²    their standard deviations
time_s                             s            frame time (only when the session has a frame rate)
=================================  ===========  ==========================================================

Optional derived columns (:func:`dapuzzo_nb.tracking.kinematics.add_kinematics`): ``V_abs`` [mm/frame] and
``A_abs`` [mm/frame²] (magnitudes), and with a frame rate ``VX_mm_s … AZ_mm_s2`` with their ``sigma_*``
(the same quantities in mm/s and mm/s²).

A trajectory is the rows of one ``point_id`` with ``status == 0`` at consecutive frames. A trajectory that
ends early gets one more row at the frame where it was lost, with NaN positions and the reason in
``status`` (never a bare NaN). 2-D mode (one camera, section 7.8) has ``u, v, sigma_u, sigma_v`` [px]
instead of the 3-D columns. Other columns are carried along by every reader and filter.

Parquet key-value metadata ``dapuzzo_nb`` holds a JSON object: ``units`` ("mm"), ``cameras`` (names),
``template`` camera, ``frame_rate_hz`` (or null), ``mode`` ("3d"/"2d"), ``session`` (path as given),
``parameters`` (the options used) and ``software`` (version) — no timestamps or host names.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

KEY_COLUMNS = ("point_id", "frame")
XYZ = ("X", "Y", "Z")
SIGMA_XYZ = ("sigma_X", "sigma_Y", "sigma_Z")
COV_XYZ = ("cov_XY", "cov_XZ", "cov_YZ")
VELOCITY = ("VX", "VY", "VZ")
SIGMA_VELOCITY = ("sigma_VX", "sigma_VY", "sigma_VZ")
ACCELERATION = ("AX", "AY", "AZ")
SIGMA_ACCELERATION = ("sigma_AX", "sigma_AY", "sigma_AZ")
UV_2D = ("u", "v")
SIGMA_UV_2D = ("sigma_u", "sigma_v")
STATUS = "status"
ORIGIN = "origin"
TIME = "time_s"
SPEED = "V_abs"  # |v| [mm/frame]
ACCEL_MAGNITUDE = "A_abs"  # |a| [mm/frame²]
VELOCITY_PER_S = ("VX_mm_s", "VY_mm_s", "VZ_mm_s")
SIGMA_VELOCITY_PER_S = ("sigma_VX_mm_s", "sigma_VY_mm_s", "sigma_VZ_mm_s")
ACCELERATION_PER_S2 = ("AX_mm_s2", "AY_mm_s2", "AZ_mm_s2")
SIGMA_ACCELERATION_PER_S2 = ("sigma_AX_mm_s2", "sigma_AY_mm_s2", "sigma_AZ_mm_s2")
ORIGIN_FIRST_CLOUD = 0
ORIGIN_REFILL = 1
METADATA_KEY = b"dapuzzo_nb"

#: units of the fixed columns (written into the metadata and docs)
UNITS = {
    **{c: "mm" for c in XYZ + SIGMA_XYZ},
    **{c: "mm^2" for c in COV_XYZ},
    **{c: "mm/frame" for c in VELOCITY + SIGMA_VELOCITY},
    **{c: "mm/frame^2" for c in ACCELERATION + SIGMA_ACCELERATION},
    **{c: "px" for c in UV_2D + SIGMA_UV_2D},
    TIME: "s",
    SPEED: "mm/frame",
    ACCEL_MAGNITUDE: "mm/frame^2",
    **{c: "mm/s" for c in VELOCITY_PER_S + SIGMA_VELOCITY_PER_S},
    **{c: "mm/s^2" for c in ACCELERATION_PER_S2 + SIGMA_ACCELERATION_PER_S2},
}


def uv_columns(camera: str) -> tuple[str, str]:
    """The image-position columns of one camera: (``u_<camera>``, ``v_<camera>``)."""
    return f"u_{camera}", f"v_{camera}"


def camera_names(table: pd.DataFrame) -> list[str]:
    """Camera names that have both ``u_<cam>`` and ``v_<cam>`` columns, in column order."""
    cols = set(table.columns)
    return [c[2:] for c in table.columns if c.startswith("u_") and f"v_{c[2:]}" in cols]


def read_metadata(path) -> dict:
    """The ``dapuzzo_nb`` JSON metadata of a Parquet trajectory file ({} for CSV or when absent)."""
    p = Path(path)
    if p.suffix.lower() != ".parquet":
        return {}
    import pyarrow.parquet as pq

    try:
        md = pq.read_schema(p).metadata or {}
    except Exception as e:  # pyarrow raises several types for corrupt files
        raise InputError(f"{p}: not a readable Parquet file ({e})") from e
    raw = md.get(METADATA_KEY)
    return json.loads(raw) if raw else {}


def read_table(path, *, require_xyz: bool = True) -> pd.DataFrame:
    """Read a trajectory table (``.parquet`` or ``.csv``) and validate it (:func:`validate_table`)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: trajectory file not found")
    suffix = p.suffix.lower()
    try:
        if suffix == ".parquet":
            table = pd.read_parquet(p)
        elif suffix in (".csv", ".txt"):
            table = pd.read_csv(p)
        else:
            raise InputError(f"{p}: unknown trajectory format {suffix!r} (use .parquet or .csv)")
    except InputError:
        raise
    except Exception as e:  # pandas/pyarrow raise many types for corrupt files
        raise InputError(f"{p}: could not be read as a trajectory table ({e})") from e
    return validate_table(table, name=str(p), require_xyz=require_xyz)


def validate_table(table: pd.DataFrame, *, name: str = "trajectories", require_xyz: bool = True) -> pd.DataFrame:
    """Check the key columns, dtypes, duplicates and NaNs; returns the table sorted by (point_id, frame).

    Rows with ``status`` != 0 (trajectory ends) may hold NaN positions; a tracked row (status 0, or any row
    of a table without ``status``) with a NaN or infinite X, Y, Z is an error naming the first such row.
    """
    if not isinstance(table, pd.DataFrame):
        raise InputError(f"{name}: expected a table (pandas DataFrame), got {type(table).__name__}")
    need = list(KEY_COLUMNS) + (list(XYZ) if require_xyz else [])
    missing = [c for c in need if c not in table.columns]
    if missing:
        raise InputError(f"{name}: missing column(s) {', '.join(missing)} (needs {', '.join(need)})")
    if len(table) == 0:
        raise InputError(f"{name}: the trajectory table is empty")
    out = table.copy()
    for c in KEY_COLUMNS:
        col = pd.to_numeric(out[c], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(col) | (np.mod(col, 1) != 0)
        if bad.any():
            raise InputError(
                f"{name}: column {c!r} must hold integers (first bad value at row {int(np.flatnonzero(bad)[0])})"
            )
        out[c] = col.astype(np.int64)
    if STATUS in out.columns:
        st = pd.to_numeric(out[STATUS], errors="coerce")
        if st.isna().any():
            raise InputError(f"{name}: column 'status' must hold integer status codes")
        out[STATUS] = st.astype(np.int64)
    if out.duplicated(list(KEY_COLUMNS)).any():
        i = int(np.flatnonzero(out.duplicated(list(KEY_COLUMNS)).to_numpy())[0])
        raise InputError(
            f"{name}: point {int(out['point_id'].iloc[i])} has two rows for frame {int(out['frame'].iloc[i])}"
        )
    if require_xyz:
        xyz = out[list(XYZ)].apply(pd.to_numeric, errors="coerce").to_numpy(float)
        tracked = out[STATUS].to_numpy() == 0 if STATUS in out.columns else np.ones(len(out), bool)
        bad = tracked & ~np.isfinite(xyz).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{name}: {int(bad.sum())} tracked row(s) with NaN or infinite X, Y, Z (first: point "
                f"{int(out['point_id'].iloc[i])}, frame {int(out['frame'].iloc[i])}); a trajectory end needs a "
                "non-zero 'status'"
            )
        out[list(XYZ)] = xyz
    return out.sort_values(list(KEY_COLUMNS), kind="stable").reset_index(drop=True)


def tracked_rows(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of tracked point-frames (``status == 0``; all rows of a table without ``status``)."""
    if STATUS not in table.columns:
        return table
    return table[table[STATUS].to_numpy() == 0]


def segment_ids(point_id, frame, tracked=None) -> np.ndarray:
    """Trajectory (segment) number of every row, -1 for rows that are not tracked.

    Rows must be sorted by (point_id, frame) (as :func:`validate_table` returns them). A new trajectory
    starts where the point changes, a frame is skipped (a gap ends a trajectory) or the previous row was
    not tracked. Numbers are 0, 1, … in row order.
    """
    pid = np.asarray(point_id, np.int64)
    fr = np.asarray(frame, np.int64)
    ok = np.ones(len(pid), bool) if tracked is None else np.asarray(tracked, bool)
    if len(pid) == 0:
        return np.empty(0, np.int64)
    start = np.ones(len(pid), bool)
    start[1:] = (pid[1:] != pid[:-1]) | (fr[1:] != fr[:-1] + 1) | ~ok[:-1]
    start &= ok
    seg = np.cumsum(start) - 1
    return np.where(ok, seg, -1).astype(np.int64)


def covariance_columns(table: pd.DataFrame) -> np.ndarray | None:
    """(n, 3, 3) point covariances [mm²] from ``sigma_X … cov_YZ`` (missing ``cov_*`` → 0); None without sigmas."""
    if not all(c in table.columns for c in SIGMA_XYZ):
        return None
    n = len(table)
    cov = np.zeros((n, 3, 3))
    for i, c in enumerate(SIGMA_XYZ):
        cov[:, i, i] = pd.to_numeric(table[c], errors="coerce").to_numpy(float) ** 2
    for (i, j), c in zip(((0, 1), (0, 2), (1, 2)), COV_XYZ):
        if c in table.columns:
            v = pd.to_numeric(table[c], errors="coerce").to_numpy(float)
            cov[:, i, j] = cov[:, j, i] = v
    return cov


def write_table(path, table: pd.DataFrame, metadata: dict | None = None) -> Path:
    """Write a trajectory table as Parquet (with the ``dapuzzo_nb`` metadata) or CSV, by the suffix of ``path``.

    Written to a temporary file in the same folder and renamed (:func:`dapuzzo_nb.fileio.atomic_write`): a failed
    write leaves nothing behind and the previous file intact.
    """
    from dapuzzo_nb.fileio import atomic_write

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise InputError(f"{p}: unknown trajectory format {suffix!r} (use .parquet or .csv)")
    if not p.parent.is_dir():
        raise InputError(f"{p}: the output folder does not exist")
    with atomic_write(p, None) as tmp:
        if suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            tbl = pa.Table.from_pandas(table.reset_index(drop=True), preserve_index=False)
            md = dict(tbl.schema.metadata or {})
            md.update(metadata_bytes(metadata or {}))
            pq.write_table(tbl.replace_schema_metadata(md), tmp)
        else:
            table.to_csv(tmp, index=False)
    return p


def metadata_bytes(metadata: dict) -> dict[bytes, bytes]:
    """Parquet key-value metadata for :data:`METADATA_KEY` (sorted keys: byte-identical output)."""
    return {METADATA_KEY: json.dumps(metadata, sort_keys=True, default=_json_default).encode()}


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


__all__ = [
    "KEY_COLUMNS",
    "XYZ",
    "SIGMA_XYZ",
    "COV_XYZ",
    "VELOCITY",
    "SIGMA_VELOCITY",
    "ACCELERATION",
    "SIGMA_ACCELERATION",
    "UV_2D",
    "SIGMA_UV_2D",
    "STATUS",
    "ORIGIN",
    "TIME",
    "SPEED",
    "ACCEL_MAGNITUDE",
    "VELOCITY_PER_S",
    "SIGMA_VELOCITY_PER_S",
    "ACCELERATION_PER_S2",
    "SIGMA_ACCELERATION_PER_S2",
    "ORIGIN_FIRST_CLOUD",
    "ORIGIN_REFILL",
    "UNITS",
    "uv_columns",
    "camera_names",
    "read_table",
    "read_metadata",
    "validate_table",
    "tracked_rows",
    "segment_ids",
    "covariance_columns",
    "metadata_bytes",
    "write_table",
]
