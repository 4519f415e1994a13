"""bench/compile.py's recorder: nested numba compiles give the caller's inclusive time and each kernel's own part."""

from __future__ import annotations


def test_the_recorder_splits_a_callers_compile_time_from_its_callees(bench):
    from numba import njit

    mod = bench("compile")

    @njit
    def callee(x):
        return x * 2.0 + 1.0

    @njit
    def caller(x):
        return callee(x) - callee(x + 1.0)

    rec = mod.CompileRecorder().install()
    try:
        assert caller(1.0) == -2.0
    finally:
        rec.uninstall()
    res = rec.summary()
    top = [r["kernel"] for r in res["top_level"]]
    assert any(k.endswith("caller") for k in top) and not any(k.endswith("callee") for k in top)
    own = {r["kernel"].rsplit(".", 1)[-1]: r["own_s"] for r in res["own"]}
    inclusive = next(r["inclusive_s"] for r in res["top_level"] if r["kernel"].endswith("caller"))
    assert 0 < own["callee"] < inclusive and 0 < own["caller"] < inclusive
    assert abs(own["caller"] + own["callee"] - inclusive) < 0.05 * inclusive + 0.01
