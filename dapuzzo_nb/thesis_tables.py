"""The thesis's published figures as data (tables 6.1-6.4, 7.1-7.3, C.1, C.2 of D'Apuzzo 2003).

The CSV files live inside the package, ``dapuzzo_nb/data/thesis/table_<name>.csv``; each starts with a
``#`` comment line (the table caption) and carries units in its column names (``_mm``, ``_px``,
``_frames``). Empty cells are values the thesis does not give (NaN in the DataFrame).

>>> load("6.2").loc[lambda d: d.quantity == "absolute error", "average_mm"].item()
0.2
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from dapuzzo_nb.errors import InputError

TABLE_NAMES = ("6.1", "6.2", "6.3", "6.4", "7.1", "7.2", "7.3", "C.1", "C.2")
DATA_DIR = Path(__file__).resolve().parent / "data" / "thesis"


def path(name: str) -> Path:
    """Path of the CSV file of thesis table ``name`` (e.g. "6.1", "C.2")."""
    key = str(name).strip().upper().removeprefix("TABLE").strip()
    if key not in TABLE_NAMES:
        raise InputError(f"thesis table {name!r} unknown; available: {', '.join(TABLE_NAMES)}")
    return DATA_DIR / f"table_{key}.csv"


def caption(name: str) -> str:
    """The caption of thesis table ``name`` (the CSV's comment line)."""
    p = path(name)
    first = p.read_text(encoding="utf-8").splitlines()[0]
    return first.lstrip("#").strip()


def load(name: str) -> pd.DataFrame:
    """Thesis table ``name`` ("6.1" … "7.3", "C.1", "C.2") as a pandas DataFrame.

    Parameter tables (C.1, C.2) keep their values as printed (strings such as "1/4", "yes", "4n").
    """
    p = path(name)
    if not p.is_file():
        raise InputError(f"thesis table file missing: {p}")
    dtype = str if p.stem.startswith("table_C") else None
    return pd.read_csv(p, comment="#", dtype=dtype, skipinitialspace=True)


def load_all() -> dict[str, pd.DataFrame]:
    """All thesis tables by name."""
    return {n: load(n) for n in TABLE_NAMES}
