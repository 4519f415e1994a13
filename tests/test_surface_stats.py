"""Table 6.1 statistics on constructed σ values with hand-computed results."""

import numpy as np
import pytest

from dapuzzo_nb import thesis_tables
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import PointCloud, precision_table


def test_constructed_example():
    a = np.array([0.1, 0.2, 0.3, 1.5, 2.0, 9.0])  # 1.5 is kept (the thesis's max σ<1.5 is 1.50)
    b = np.array([0.2, 0.2, 0.4, 0.4])
    cloud = PointCloud(np.zeros((4, 3)), sigma=b)
    t = precision_table({"1 pixel": a, "2 pixels": cloud})
    assert list(t.columns) == ["points", "σ̄", "std.dev.", "max σ", "σ̄<1.5", "std.dev.<1.5", "max σ<1.5", "- pt"]
    r = t.loc["1 pixel"]
    assert r["points"] == 6 and r["- pt"] == 2
    assert r["σ̄"] == pytest.approx(13.1 / 6)
    assert r["std.dev."] == pytest.approx(np.sqrt(np.sum((a - 13.1 / 6) ** 2) / 5))  # sample std (ddof = 1)
    assert r["max σ"] == 9.0
    assert r["σ̄<1.5"] == pytest.approx(0.525)
    assert r["std.dev.<1.5"] == pytest.approx(np.sqrt((0.425**2 + 0.325**2 + 0.225**2 + 0.975**2) / 3))
    assert r["max σ<1.5"] == 1.5
    r2 = t.loc["2 pixels"]
    assert (r2["points"], r2["σ̄"], r2["std.dev."], r2["max σ"], r2["- pt"]) == (
        4,
        pytest.approx(0.3),
        pytest.approx(np.sqrt(0.04 / 3)),
        0.4,
        0,
    )
    assert r2["σ̄<1.5"] == r2["σ̄"]
    # a different threshold (table 7.2 uses 4 mm), rounding
    t4 = precision_table({"x": a}, blunder_mm=4.0, decimals=2)
    assert t4.loc["x", "- pt"] == 1 and t4.loc["x", "σ̄<4"] == pytest.approx(0.82)


def test_data_columns_match_thesis_csv():
    t = precision_table({"8 pixels": [0.1, 0.3]}, columns="data")
    ref = thesis_tables.load("6.1")
    assert list(t.columns) == [c for c in ref.columns if c not in ("surface", "step_px")]
    assert t.index.name == "surface"


def test_bad_input():
    with pytest.raises(InputError, match="σ"):
        precision_table({"a": PointCloud(np.zeros((2, 3)))})
    with pytest.raises(InputError, match="'b'"):
        precision_table({"b": [0.1, np.nan]})
    with pytest.raises(InputError, match="no clouds"):
        precision_table({})
    assert precision_table({"one": [0.3]}).loc["one", "std.dev."] == 0.0
    with pytest.raises(InputError, match="columns"):
        precision_table({"a": [0.1]}, columns="latex")
