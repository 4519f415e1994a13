"""Statistics of the comparison (thesis §6.2 table 6.1, §6.4 tables 6.2–6.4, §6.5).

All values in millimetres. Functions take plain arrays and return small frozen dataclasses or
pandas DataFrames laid out like the thesis's tables.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

DEFAULT_BANDS_MM = (0.1, 0.2, 0.5)


@dataclass(frozen=True)
class DistanceStats:
    """Average, standard deviation (n − 1), minimum, maximum and RMS of a set of distances [mm]."""

    n: int
    mean_mm: float
    std_mm: float
    min_mm: float
    max_mm: float
    rms_mm: float

    def as_dict(self) -> dict:
        return asdict(self)


def _finite(values, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise InputError(f"{name}: no distances to summarise (empty overlap?)")
    if not np.isfinite(a).all():
        raise InputError(f"{name}: {int((~np.isfinite(a)).sum())} distances are NaN/inf; pass only valid ones")
    return a


def distance_stats(distances_mm, name: str = "distances") -> DistanceStats:
    """Summary of finite distances [mm] (std with n − 1 degrees of freedom, 0 for one value)."""
    a = _finite(distances_mm, name)
    return DistanceStats(
        n=int(a.size),
        mean_mm=float(a.mean()),
        std_mm=float(a.std(ddof=1)) if a.size > 1 else 0.0,
        min_mm=float(a.min()),
        max_mm=float(a.max()),
        rms_mm=float(np.sqrt(np.mean(a * a))),
    )


def table_6_2(signed_mm) -> pd.DataFrame:
    """Table 6.2: distance reference → measured data, signed ("error") and absolute: average,
    std.dev., min, max [mm]."""
    s = distance_stats(signed_mm, "signed distances")
    a = distance_stats(np.abs(_finite(signed_mm, "signed distances")), "absolute distances")
    return pd.DataFrame(
        [[s.mean_mm, s.std_mm, s.min_mm, s.max_mm], [a.mean_mm, a.std_mm, a.min_mm, a.max_mm]],
        index=pd.Index(["error", "absolute error"], name="distance [mm]"),
        columns=["average", "std.dev.", "min", "max"],
    )


def table_6_3(distances_mm) -> pd.DataFrame:
    """Table 6.3: absolute distance measured surface → reference: average, std.dev., min, max [mm]."""
    a = distance_stats(np.abs(_finite(distances_mm, "distances")), "absolute distances")
    return pd.DataFrame(
        [[a.mean_mm, a.std_mm, a.min_mm, a.max_mm]],
        index=pd.Index(["absolute error"], name="distance [mm]"),
        columns=["average", "std.dev.", "min", "max"],
    )


def tolerance_bands(signed_mm, bands_mm=DEFAULT_BANDS_MM) -> pd.DataFrame:
    """Share of distances within ±b for each band b [mm] (as deviation reports give it), in %."""
    a = np.abs(_finite(signed_mm, "signed distances"))
    rows = []
    for b in bands_mm:
        if not b > 0:
            raise InputError(f"bands_mm: tolerance bands must be > 0 mm, got {b}")
        k = int(np.count_nonzero(a <= b))
        rows.append((f"±{b:g} mm", float(b), k, 100.0 * k / a.size))
    return pd.DataFrame(rows, columns=["band", "tolerance_mm", "n_within", "share_%"]).set_index("band")


def precision_summary(sigma_mm, blunder_mm: float = 1.5) -> dict:
    """Table 6.1 row from Helmert point errors σ = √tr(Q) [mm] (eq. 6.1): all points and those with
    σ ≤ ``blunder_mm`` (the thesis: 1.5 mm), and the number of blunders
    (:func:`dapuzzo_nb.surface.stats.precision_row` with this module's column names)."""
    from dapuzzo_nb.surface.stats import precision_row

    keys = ("points", "sigma_mean", "std_dev", "max_sigma", "sigma_mean_ok", "std_dev_ok", "max_sigma_ok", "blunders")
    return dict(zip(keys, precision_row(_finite(sigma_mm, "sigma_mm"), blunder_mm)))


def table_6_1(sigmas_by_surface: dict, blunder_mm: float = 1.5) -> pd.DataFrame:
    """Table 6.1: theoretical precision of each point cloud, ``{"1 pixel": sigma_array, ...}``."""
    if not sigmas_by_surface:
        raise InputError("sigmas_by_surface: no point clouds given")
    rows = {name: precision_summary(s, blunder_mm) for name, s in sigmas_by_surface.items()}
    df = pd.DataFrame.from_dict(rows, orient="index")
    df.index.name = "surface"
    return df


def table_6_4(rows: dict) -> pd.DataFrame:
    """Table 6.4 from ``{"2 pixels": SurfaceStats, ...}`` (see :func:`dapuzzo_nb.compare.surface_to_surface`)."""
    if not rows:
        raise InputError("rows: no surfaces given")
    df = pd.DataFrame(
        [[r.n_points, r.mean_mm, r.std_mm, r.max_mm] for r in rows.values()],
        index=pd.Index(list(rows), name="surface"),
        columns=["points", "average distance", "std. dev.", "maximal distance"],
    )
    return df


def consistency_table(
    alignment_error_mm: float, mean_sigma_mm: float | None, mean_abs_distance_mm: float, thesis=(0.19, 0.20, 0.20)
) -> pd.DataFrame:
    """Section 6.5's consistency check side by side: alignment average error, mean theoretical
    precision σ̄ of the forward intersection and mean absolute distance to the reference [mm]."""
    ours = [alignment_error_mm, np.nan if mean_sigma_mm is None else mean_sigma_mm, mean_abs_distance_mm]
    return pd.DataFrame(
        {"ours [mm]": ours, "thesis [mm]": list(thesis)},
        index=pd.Index(
            ["alignment average error", "mean theoretical precision σ̄", "mean absolute distance"], name="quantity"
        ),
    )


def histogram(values_mm, *, bin_width_mm: float = 0.05, range_mm=None) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin edges [mm] of a distance distribution (figs. 6.13, 6.14)."""
    a = _finite(values_mm, "distances")
    if not bin_width_mm > 0:
        raise InputError(f"bin_width_mm must be > 0, got {bin_width_mm}")
    lo, hi = (float(a.min()), float(a.max())) if range_mm is None else map(float, range_mm)
    lo = np.floor(lo / bin_width_mm) * bin_width_mm
    hi = max(np.ceil(hi / bin_width_mm) * bin_width_mm, lo + bin_width_mm)
    edges = np.arange(lo, hi + 0.5 * bin_width_mm, bin_width_mm)
    counts, edges = np.histogram(a, bins=edges)
    return counts, edges


# thesis CSV columns (data/thesis/table_*.csv) → the columns of our tables
_THESIS_COLUMNS = {
    "6.1": (
        "surface",
        {
            "points": "points",
            "sigma_mean_mm": "sigma_mean",
            "sigma_std_mm": "std_dev",
            "sigma_max_mm": "max_sigma",
            "sigma_mean_lt1.5_mm": "sigma_mean_ok",
            "sigma_std_lt1.5_mm": "std_dev_ok",
            "sigma_max_lt1.5_mm": "max_sigma_ok",
            "blunders": "blunders",
        },
    ),
    "6.2": ("quantity", {"average_mm": "average", "std_mm": "std.dev.", "min_mm": "min", "max_mm": "max"}),
    "6.3": ("quantity", {"average_mm": "average", "std_mm": "std.dev.", "min_mm": "min", "max_mm": "max"}),
    "6.4": (
        "surface",
        {
            "points": "points",
            "average_distance_mm": "average distance",
            "std_mm": "std. dev.",
            "max_distance_mm": "maximal distance",
        },
    ),
}


def with_thesis(name: str, ours: pd.DataFrame) -> pd.DataFrame:
    """Our table ``name`` ("6.1" … "6.4") beside the thesis's values (``dapuzzo_nb.thesis_tables``),
    as columns (ours|thesis, column); rows the thesis does not have stay NaN. Without the thesis
    tables installed only our values are returned (under "ours")."""
    if name not in _THESIS_COLUMNS:
        raise InputError(f"name: expected one of {', '.join(_THESIS_COLUMNS)}, got {name!r}")
    try:
        from dapuzzo_nb.thesis_tables import load
    except ImportError:
        return pd.concat({"ours": ours}, axis=1)
    key, cols = _THESIS_COLUMNS[name]
    th = load(name).set_index(key).rename(columns=cols)
    th = th[[c for c in ours.columns if c in th.columns]]
    th.index.name = ours.index.name
    return pd.concat({"ours": ours, "thesis": th.reindex(ours.index)}, axis=1)
