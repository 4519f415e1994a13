"""The thesis tables as data: values checked against the thesis text (chapters 6-7, appendix C)."""

import math
import re
from pathlib import Path

import pytest

from dapuzzo_nb import thesis_tables as tt
from dapuzzo_nb.errors import InputError

THESIS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "thesis_ch6-8_appA-C.txt"


def test_all_tables_load_with_rows():
    tables = tt.load_all()
    assert set(tables) == set(tt.TABLE_NAMES)
    rows = {k: len(v) for k, v in tables.items()}
    assert rows == {"6.1": 6, "6.2": 2, "6.3": 1, "6.4": 5, "7.1": 2, "7.2": 1, "7.3": 2, "C.1": 17, "C.2": 13}


def test_table_6_1_values():
    t = tt.load("6.1").set_index("step_px")
    assert t.loc[1, "points"] == 92216
    assert t.loc[1, "sigma_mean_mm"] == pytest.approx(0.21)
    assert t.loc[1, "sigma_max_mm"] == pytest.approx(9.12)
    assert t.loc[1, "blunders"] == 476
    assert t.loc[6, "sigma_max_lt1.5_mm"] == pytest.approx(1.35)
    assert math.isnan(t.loc[8, "blunders"])  # the thesis gives "-"
    assert t["points"].tolist() == [92216, 22944, 10152, 5722, 2532, 1428]


def test_tables_6_2_to_6_4_and_7():
    t62 = tt.load("6.2").set_index("quantity")
    assert t62.loc["error", "average_mm"] == pytest.approx(-0.02)
    assert t62.loc["absolute error", "std_mm"] == pytest.approx(0.18)
    assert tt.load("6.3")["max_mm"].item() == pytest.approx(1.36)
    t64 = tt.load("6.4").set_index("step_px")
    assert t64.loc[6, "max_distance_mm"] == pytest.approx(1.48)
    t71 = tt.load("7.1").set_index("sequence")
    assert (t71.loc["Walking", "width_px"], t71.loc["Walking", "height_px"]) == (768, 288)
    assert t71.loc["Baseball", "matched_points"] == 10052
    assert tt.load("7.2")["ignored_points"].item() == 2387
    t73 = tt.load("7.3").set_index("sequence")
    assert t73.loc["Baseball", "trajectories"] == 121292
    assert t73.loc["Walking", "length_after_filtering_frames"] == pytest.approx(12.9)


def test_parameter_tables_keep_printed_values():
    c1 = tt.load("C.1").set_index("parameter")
    assert c1.loc["search shift", "Max"] == "1/4"
    assert c1.loc["epi weight in P", "Baseball"] == "2n"
    assert c1.loc["bigger p. size x y [pixels]", "Naoko"] == "17"
    c2 = tt.load("C.2").set_index("parameter")
    assert c2.loc["density threshold"].tolist() == ["23", "20"]
    assert c2.loc["first search size x y [pixels]", "Walking"] == "101"


@pytest.mark.skipif(not THESIS.is_file(), reason="thesis text not available")
def test_numeric_rows_appear_in_thesis_text():
    """Every numeric row of tables 6.1-7.3 occurs verbatim (tab-separated) in the thesis text."""
    text = THESIS.read_text(encoding="utf-8")
    lines = [re.sub(r"<[^>]+>", "", ln).split("\t") for ln in text.splitlines()]
    for name in ("6.1", "6.2", "6.3", "6.4", "7.3"):
        t = tt.load(name)
        numeric = t.select_dtypes("number").drop(columns=["step_px"], errors="ignore")
        for _, row in numeric.iterrows():
            vals = [v for v in row.tolist() if not math.isnan(v)]
            found = False
            for cells in lines:
                nums = []
                for c in cells:
                    try:
                        nums.append(float(c))
                    except ValueError:
                        pass
                if len(nums) == len(vals) and all(math.isclose(a, b) for a, b in zip(nums, vals)):
                    found = True
                    break
            assert found, f"table {name} row {vals} not in thesis text"


def test_caption_and_unknown_name():
    assert tt.caption("7.3").startswith("Table 7.3")
    assert tt.load("table C.2").shape == (13, 3)
    with pytest.raises(InputError, match="9.9"):
        tt.load("9.9")


def test_printed_parameter_tables_match_the_dataframes():
    # the csv reader the presets use gives the strings pandas gives (the measuring path does not import pandas)
    from dapuzzo_nb.thesis_tables import load, printed

    for name in ("C.1", "C.2"):
        t = load(name).set_index("parameter")
        p = printed(name)
        assert list(p) == list(t.columns)
        assert p == {c: {str(k): str(v) for k, v in t[c].items()} for c in t.columns}


def test_measuring_path_imports_neither_pandas_nor_matplotlib():
    # 82 MB of peak RSS of `dapuzzo measure` (docs/performance.md): pandas only where a table is made
    import subprocess
    import sys

    code = (
        "import sys, dapuzzo_nb.pipeline.measure, dapuzzo_nb.cli.measure, dapuzzo_nb.matching.presets as p; "
        "p.dense_preset('dummy'); print(sorted(m for m in ('pandas', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
