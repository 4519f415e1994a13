"""Reading CMM reference data (thesis §6.1, fig. 6.4: 2448 points in 37 profiles).

CSV with a header naming ``x,y,z`` or ``x_mm,y_mm,z_mm`` (any case) and an optional ``profile``
(or ``profile_id``) column; headerless numeric CSV (x y z [profile]); comma, semicolon or
whitespace separated; ``#`` comments. PLY goes through :func:`dapuzzo_nb.surface.io.read_point_cloud`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

_AXES = (("x_mm", "y_mm", "z_mm"), ("x", "y", "z"))
_PROFILE = ("profile", "profile_id", "profiles")


def _sep(line: str) -> str:
    return "," if "," in line else ";" if ";" in line else r"\s+"


def read_reference(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Reference points (n, 3) [in the file's unit] and profile ids (n,) int or None."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: reference file not found")
    if p.suffix.lower() == ".ply":
        from dapuzzo_nb.surface.io import read_point_cloud

        try:
            cloud = read_point_cloud(p)
        except InputError as exc:
            raise InputError(f"{p}: {exc}" if str(p) not in str(exc) else str(exc)) from None
        prof = cloud.diagnostics.get("profile") if getattr(cloud, "diagnostics", None) else None
        return cloud.xyz, None if prof is None else np.asarray(prof).astype(np.int64)
    if p.suffix.lower() not in (".csv", ".txt", ".xyz"):
        raise InputError(f"{p}: unknown reference format {p.suffix!r} (expected .csv, .txt, .xyz or .ply)")
    with open(p, encoding="utf-8", errors="replace") as f:
        first = ""
        for line in f:
            if line.strip() and not line.lstrip().startswith("#"):
                first = line
                break
    if not first:
        raise InputError(f"{p}: empty reference file")
    sep = _sep(first)
    tokens = [t for t in re.split(sep, first.strip()) if t]
    try:
        [float(t) for t in tokens]
        header = None
    except ValueError:
        header = 0
    try:
        df = pd.read_csv(p, sep=sep, comment="#", header=header, engine="python" if sep == r"\s+" else "c")
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{p}: corrupt reference CSV ({exc})") from None
    if header is None:
        if df.shape[1] < 3:
            raise InputError(f"{p}: a headerless reference needs at least 3 columns (x y z [profile])")
        cols = list(df.columns)
        xyz_cols, prof_col = cols[:3], cols[3] if df.shape[1] >= 4 else None
    else:
        lower = {str(c).strip().lower(): c for c in df.columns}
        xyz_cols = None
        for names in _AXES:
            if all(n in lower for n in names):
                xyz_cols = [lower[n] for n in names]
                break
        if xyz_cols is None:
            raise InputError(
                f"{p}: reference CSV needs columns x,y,z or x_mm,y_mm,z_mm; found {', '.join(map(str, df.columns))}"
            )
        prof_col = next((lower[n] for n in _PROFILE if n in lower), None)
    try:
        xyz = df[xyz_cols].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{p}: reference coordinates are not all numeric") from None
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise InputError(
            f"{p}: {int(bad.sum())} reference rows have missing/NaN coordinates (first at data row "
            f"{int(np.flatnonzero(bad)[0]) + 1})"
        )
    if len(xyz) == 0:
        raise InputError(f"{p}: no reference points")
    prof = None
    if prof_col is not None:
        try:
            prof = df[prof_col].to_numpy(dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{p}: the profile column is not numeric") from None
        if not np.isfinite(prof).all():
            raise InputError(f"{p}: the profile column has missing values")
        prof = prof.astype(np.int64)
    return np.ascontiguousarray(xyz), prof
