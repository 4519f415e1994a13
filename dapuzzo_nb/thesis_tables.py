"""The thesis's published figures as data (tables 6.1-6.4, 7.1-7.3, C.1, C.2 of D'Apuzzo 2003).

The CSV files live inside the package, ``dapuzzo_nb/data/thesis/table_<name>.csv``; each starts with a
``#`` comment line (the table caption) and carries units in its column names (``_mm``, ``_px``,
``_frames``). Empty cells are values the thesis does not give (NaN in the DataFrame).

>>> load("6.2").loc[lambda d: d.quantity == "absolute error", "average_mm"].item()
0.2
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING

from dapuzzo_nb.errors import InputError

if TYPE_CHECKING:  # pandas is imported where a table is loaded: the measuring path reads C.1 / C.2 without it
    import pandas as pd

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
    import pandas as pd

    dtype = str if p.stem.startswith("table_C") else None
    return pd.read_csv(p, comment="#", dtype=dtype, skipinitialspace=True)


def printed(name: str) -> dict[str, dict[str, str]]:
    """A parameter table (C.1, C.2) as printed: {column: {parameter: value string}}, read with the csv module (the
    same strings as :func:`load`; an empty cell is "nan", as pandas gives it)."""
    p = path(name)
    if not p.is_file():
        raise InputError(f"thesis table file missing: {p}")
    with p.open(encoding="utf-8", newline="") as fh:
        rows = [r for r in csv.reader(fh, skipinitialspace=True) if r and not r[0].startswith("#")]
    header, body = rows[0], rows[1:]
    if header[0] != "parameter":
        raise InputError(f"{p}: not a parameter table (first column {header[0]!r})")
    return {c: {r[0]: (r[i] if i < len(r) and r[i] != "" else "nan") for r in body} for i, c in enumerate(header) if i}


def load_all() -> dict[str, pd.DataFrame]:
    """All thesis tables by name."""
    return {n: load(n) for n in TABLE_NAMES}
