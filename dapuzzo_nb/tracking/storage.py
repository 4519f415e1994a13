"""Storage of the tracking results (thesis 7.4): written frame by frame, converted at the end.

While tracking, every frame's rows go to a crash-safe frame-major log (:class:`TrajectoryLog`, a
:class:`dapuzzo_nb.fileio.ChunkLog` with one chunk per frame), so a killed run keeps every finished frame and
memory does not grow with the sequence. At the end :func:`finalize` streams the log into the trajectory table
(:mod:`dapuzzo_nb.tracking.table`; Parquet or CSV) frame by frame, adding velocity and acceleration from a
window of three frames (:func:`dapuzzo_nb.tracking.kinematics.finite_differences`), and renames it into place
only when complete.

The two text formats of section 7.4 (the point lists of every frame between ``-1`` lines, "frame-major", as the
thesis wrote them while tracking, and the same per point, "point-major", after conversion) are written and read
by :func:`write_text` / :func:`read_text` (image coordinates of every camera per line; in the columns of the
trajectory table: ``point_id, frame, u_<cam>, v_<cam>, …``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import ChunkLog, OutputLock, atomic_write, iter_chunk_log, read_chunk_log
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.kinematics import finite_differences

COV6 = ("cov_XX", "cov_XY", "cov_XZ", "cov_YY", "cov_YZ", "cov_ZZ")
_COV_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def log_columns(cameras, three_d: bool) -> list[str]:
    """The columns of the frame-major log: point_id, frame, status, origin, then X Y Z and the covariance (3-D
    mode), u_<cam> v_<cam> per camera and their σ."""
    cols = ["point_id", "frame", "status", "origin"]
    if three_d:
        cols += [*T.XYZ, *COV6]
    for c in cameras:
        cols += [*T.uv_columns(c), f"sigma_u_{c}", f"sigma_v_{c}"]
    return cols


class TrajectoryLog:
    """The frame-major log of a tracking run (one :class:`~dapuzzo_nb.fileio.ChunkLog` chunk per frame)."""

    def __init__(self, path, cameras, three_d: bool, header: dict, *, resume: bool = False):
        self.cameras = list(cameras)
        self.three_d = bool(three_d)
        self.columns = log_columns(self.cameras, self.three_d)
        self.log = ChunkLog(path, {**header, "columns": self.columns}, len(self.columns), resume=resume)

    def write_frame(self, frame, point_id, origin, uv, sigma_uv, xyz=None, cov=None, ended_id=(), ended_status=()):
        """The tracked points of ``frame`` (uv, σ (n, k, 2); xyz (n, 3), cov (n, 3, 3) in 3-D mode) and the
        trajectories that ended at this frame (their ids and statuses: rows with NaN positions)."""
        n = len(point_id)
        m = len(ended_id)
        rows = np.full((n + m, len(self.columns)), np.nan)
        rows[:, 1] = frame
        rows[:n, 0] = point_id
        rows[:n, 2] = S.OK
        rows[:n, 3] = origin
        rows[n:, 0] = ended_id
        rows[n:, 2] = ended_status
        j = 4
        if self.three_d and n:
            rows[:n, j : j + 3] = xyz
            for q, (a, b) in enumerate(_COV_INDEX):
                rows[:n, j + 3 + q] = cov[:, a, b]
        j += 9 if self.three_d else 0
        for c in range(len(self.cameras)):
            rows[:n, j : j + 2] = uv[:, c]
            rows[:n, j + 2 : j + 4] = sigma_uv[:, c]
            j += 4
        self.log.append(rows)

    def close(self):
        self.log.close()


def read_log(path) -> tuple[dict, pd.DataFrame]:
    """(header, the log's rows as a DataFrame) — every complete frame written so far."""
    header, rows = read_chunk_log(path)
    df = pd.DataFrame(rows, columns=header["columns"])
    for c in ("point_id", "frame", "status", "origin"):
        df[c] = df[c].to_numpy(np.float64).round().astype(np.int64) if c != "origin" else df[c]
    return header, df


def _frame_blocks(chunks, frame_col: int):
    """(frame, rows) of each frame of a frame-major log read chunk by chunk (frames increasing; a frame may span
    chunks)."""
    pending_f, pending = None, []
    for rows in chunks:
        for f, a, b in _frames_of(rows, frame_col):
            if f != pending_f and pending:
                yield pending_f, np.concatenate(pending)
                pending = []
            pending_f = f
            pending.append(rows[a:b])
    if pending:
        yield pending_f, np.concatenate(pending)


def _frames_of(rows: np.ndarray, frame_col: int):
    """Row ranges of each frame (the log is frame-major: one chunk per frame, frames increasing)."""
    f = rows[:, frame_col]
    cut = np.flatnonzero(np.diff(f) != 0) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(f)]])
    return [(int(f[a]), a, b) for a, b in zip(starts, ends)]


def _frame_table(cols, rows) -> pd.DataFrame:
    df = pd.DataFrame(rows, columns=cols)
    for c in ("point_id", "frame", "status"):
        df[c] = df[c].round().astype(np.int64)
    df["origin"] = np.nan_to_num(df["origin"].to_numpy(), nan=0).astype(np.int8)
    return df.sort_values("point_id", kind="stable").reset_index(drop=True)


def _kinematics_of_frame(prev: pd.DataFrame | None, cur: pd.DataFrame, nxt: pd.DataFrame | None, three_d: bool):
    """Velocity and acceleration columns of the tracked rows of ``cur`` from the tracked rows of the frames
    before and after (the same formulas as the whole-table computation)."""
    tracked = cur["status"].to_numpy() == S.OK
    if not three_d or not tracked.any():
        return cur
    ids = cur["point_id"].to_numpy()[tracked]
    mid = []
    blocks = []
    for df in (prev, cur, nxt):
        if df is None:
            blocks.append(None)
            continue
        t = df[df["status"].to_numpy() == S.OK]
        blocks.append(t.set_index("point_id"))
    # rows of each point: [prev, cur, next] where tracked (contiguous per point, in frame order)
    seg_rows = []
    for which, b in enumerate(blocks):
        if b is None:
            continue
        present = np.isin(ids, b.index.to_numpy())
        sub = b.loc[ids[present]]
        seg_rows.append((which, np.nonzero(present)[0], sub))
    n_rows = sum(len(s[1]) for s in seg_rows)
    seg = np.empty(n_rows, np.int64)
    order_key = np.empty(n_rows, np.int64)
    xyz = np.empty((n_rows, 3))
    cov = np.empty((n_rows, 3, 3))
    pos = 0
    for which, idx, sub in seg_rows:
        m = len(idx)
        seg[pos : pos + m] = idx
        order_key[pos : pos + m] = idx * 3 + which
        xyz[pos : pos + m] = sub[list(T.XYZ)].to_numpy()
        c6 = sub[list(COV6)].to_numpy()
        for q, (a, b_) in enumerate(_COV_INDEX):
            cov[pos : pos + m, a, b_] = c6[:, q]
            cov[pos : pos + m, b_, a] = c6[:, q]
        if which == 1:
            mid.append(np.arange(pos, pos + m))
        pos += m
    o = np.argsort(order_key, kind="stable")
    inv = np.empty_like(o)
    inv[o] = np.arange(len(o))
    fd = finite_differences(seg[o], xyz[o], cov[o])
    cur_rows = inv[np.concatenate(mid)]  # the cur rows in sorted order, in the order of ids
    out = cur.copy()
    for name, key, cols in (("v", "v", T.VELOCITY), ("a", "a", T.ACCELERATION)):
        vals = np.full((len(cur), 3), np.nan)
        vals[tracked] = fd[key][cur_rows]
        out[list(cols)] = vals
        sig = np.full((len(cur), 3), np.nan)
        sig[tracked] = np.sqrt(fd["var_" + name][cur_rows])
        out[list(T.SIGMA_VELOCITY if name == "v" else T.SIGMA_ACCELERATION)] = sig
    return out


def _table_columns(df: pd.DataFrame, cameras, three_d: bool, frame_rate_hz) -> pd.DataFrame:
    """The trajectory table's columns (docs: tracking.table) from a frame of the log."""
    out = df[["point_id", "frame"]].copy()
    if three_d:
        out[list(T.XYZ)] = df[list(T.XYZ)]
        cov = df[list(COV6)].to_numpy()
        with np.errstate(invalid="ignore"):
            out[list(T.SIGMA_XYZ)] = np.sqrt(cov[:, [0, 3, 5]])
        out[list(T.COV_XYZ)] = cov[:, [1, 2, 4]]
        for c in (*T.VELOCITY, *T.SIGMA_VELOCITY, *T.ACCELERATION, *T.SIGMA_ACCELERATION):
            out[c] = df[c] if c in df else np.nan
    for c in cameras:
        for col in T.uv_columns(c):
            out[col] = df[col]
    if not three_d and len(cameras) == 1:
        c = cameras[0]
        out[list(T.UV_2D)] = df[list(T.uv_columns(c))].to_numpy()
        out[list(T.SIGMA_UV_2D)] = df[[f"sigma_u_{c}", f"sigma_v_{c}"]].to_numpy()
    out[T.STATUS] = df["status"]
    out[T.ORIGIN] = df["origin"]
    if frame_rate_hz:
        out[T.TIME] = out["frame"] / float(frame_rate_hz)
    return out


def finalize(log_path, out_path, *, frame_rate_hz=None, metadata: dict | None = None) -> dict:
    """Convert the frame-major log into the trajectory table at ``out_path`` (``.parquet`` row group by row
    group, or ``.csv``), with velocity and acceleration; written to a temporary file and renamed. Returns a
    summary: {"frames", "trajectories", "point_frames", "per_frame", "mean_length"} (the columns of table 7.3)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    header, chunks = iter_chunk_log(log_path)  # frame by frame: memory does not grow with the sequence
    cols = header["columns"]
    cameras = header["cameras"]
    three_d = bool(header["three_d"])
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise InputError(f"{out_path}: trajectory table format {suffix!r} unknown (use .parquet or .csv)")
    blocks = _frame_blocks(chunks, cols.index("frame"))
    first = next(blocks, None)
    if first is None:
        raise InputError(f"{log_path}: no frame was tracked")
    meta = T.metadata_bytes(
        {
            **(metadata or {}),
            "cameras": cameras,
            "units": "mm",
            "frame_rate_hz": frame_rate_hz,
            "mode": "3d" if three_d else "2d",
        }
    )
    tracked_ids: list[np.ndarray] = []
    n_rows = 0
    n_frames = 0
    with atomic_write(out_path, None) as tmp:
        writer = None
        first_csv = True
        prev, cur = None, _frame_table(cols, first[1])
        while cur is not None:
            n_frames += 1
            nb = next(blocks, None)
            nxt = None if nb is None else _frame_table(cols, nb[1])
            t = _table_columns(_kinematics_of_frame(prev, cur, nxt, three_d), cameras, three_d, frame_rate_hz)
            tracked = t[T.STATUS].to_numpy() == S.OK
            tracked_ids.append(t["point_id"].to_numpy()[tracked])
            n_rows += int(tracked.sum())
            if suffix == ".parquet":
                at = pa.Table.from_pandas(t, preserve_index=False)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, at.schema.with_metadata(meta))
                writer.write_table(at.cast(writer.schema))
            else:
                t.to_csv(tmp, mode="w" if first_csv else "a", header=first_csv, index=False)
                first_csv = False
            prev, cur = cur, nxt
        if writer is not None:
            writer.close()
    ids = np.concatenate(tracked_ids) if tracked_ids else np.empty(0, np.int64)
    lengths = np.unique(ids, return_counts=True)[1]  # tracked frames per point
    return {
        "frames": n_frames,
        "trajectories": int(len(lengths)),
        "point_frames": int(n_rows),
        "per_frame": float(n_rows / n_frames),
        "mean_length": float(lengths.mean()) if len(lengths) else 0.0,
    }


# ---- the text formats of section 7.4 ------------------------------------------------------------------------
def write_text(path, table: pd.DataFrame, layout: str = "frame-major") -> Path:
    """Write the tracked rows of a trajectory table in the text format of thesis 7.4: blocks of "frame number"
    then "point number u1 v1 u2 v2 …" lines, each block ended by ``-1`` (``layout="frame-major"``), or blocks per
    point with "frame number u1 v1 …" lines (``"point-major"``). A header comment names the cameras."""
    if layout not in ("frame-major", "point-major"):
        raise InputError(f"layout {layout!r}: use 'frame-major' or 'point-major'")
    tab = T.tracked_rows(T.validate_table(table, require_xyz=False))
    cams = T.camera_names(tab)
    if not cams:
        raise InputError("write_text: the table has no u_<camera>, v_<camera> columns")
    uvcols = [col for c in cams for col in T.uv_columns(c)]
    outer, inner = ("frame", "point_id") if layout == "frame-major" else ("point_id", "frame")
    tab = tab.sort_values([outer, inner], kind="stable")
    lines = [f"# dapuzzo_nb trajectories, {layout}; cameras: {' '.join(cams)} (u v per camera, px)"]
    vals = tab[uvcols].to_numpy()
    keys = tab[outer].to_numpy()
    sub = tab[inner].to_numpy()
    i = 0
    while i < len(tab):
        j = i
        while j < len(tab) and keys[j] == keys[i]:
            j += 1
        lines.append(str(int(keys[i])))
        for r in range(i, j):
            coords = "    ".join(f"{vals[r, 2 * q]:.4f} {vals[r, 2 * q + 1]:.4f}" for q in range(len(cams)))
            lines.append(f"  {int(sub[r])}  {coords}")
        lines.append("-1")
        i = j
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return Path(path)


def read_text(path) -> pd.DataFrame:
    """Read a text file of :func:`write_text` (either layout) back into a table point_id, frame, u_<cam>, v_<cam>."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: not found")
    text = p.read_text(encoding="utf-8").splitlines()
    if not text or not text[0].startswith("# dapuzzo_nb trajectories"):
        raise InputError(f"{p}: not a dapuzzo_nb trajectory text file (header line missing)")
    layout = "point-major" if "point-major" in text[0] else "frame-major"
    cams = text[0].split("cameras:")[1].split("(")[0].split()
    recs = []
    key = None
    for no, line in enumerate(text[1:], start=2):
        s = line.strip()
        if not s:
            continue
        if s == "-1":
            key = None
            continue
        parts = s.split()
        if key is None:
            if len(parts) != 1:
                raise InputError(f"{p}, line {no}: expected a {'frame' if layout == 'frame-major' else 'point'} number")
            key = int(parts[0])
            continue
        if len(parts) != 1 + 2 * len(cams):
            raise InputError(f"{p}, line {no}: expected {1 + 2 * len(cams)} numbers, got {len(parts)}")
        sub = int(parts[0])
        frame, pid = (key, sub) if layout == "frame-major" else (sub, key)
        recs.append((frame, pid, *map(float, parts[1:])))
    cols = ["frame", "point_id"] + [c for cam in cams for c in T.uv_columns(cam)]
    df = pd.DataFrame(recs, columns=cols)
    df["status"] = S.OK
    return df[["point_id", "frame", *cols[2:], "status"]].sort_values(["point_id", "frame"]).reset_index(drop=True)


def remove_partial(*paths) -> None:
    """Delete the partial files of a finished run (its log and state)."""
    for p in paths:
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


__all__ = [
    "TrajectoryLog",
    "read_log",
    "finalize",
    "log_columns",
    "write_text",
    "read_text",
    "remove_partial",
    "OutputLock",
]
