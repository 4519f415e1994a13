"""bench/lsm_textures.py on two textures and few points: the table and the counts against issue 15's targets."""

from __future__ import annotations


def test_two_textures_summary(bench):
    T = bench("lsm_textures")
    doc = T.run(["speckle", "moon"], repeats=1, points=400, size=160)
    assert set(doc["rows"]) == {"speckle", "moon"}
    assert doc["rows"]["moon"]["hold_out"] and not doc["rows"]["speckle"]["hold_out"]
    for r in doc["rows"].values():
        assert r["adaptive_speed"] > 0 and r["adaptive_rms"] > 0 and r["lk13_rms_px"] > 0
        assert r["rms_ok"] == (r["adaptive_rms"] <= 1.0) and r["speed_ok"] == (r["adaptive_speed"] >= 0.2)
    s = doc["summary"]
    assert s["textures"] == 2 and s["hold_out"] == 1
    assert s["rms_met"] == sum(r["rms_ok"] for r in doc["rows"].values())
    strained = T.run(["speckle"], repeats=1, points=300, size=160, strain=0.02, rotation_deg=3.0)
    r = strained["rows"]["speckle"]
    assert "speed_ok" not in r and r["rms_ok"] == (r["adaptive_rms"] <= 0.6)
    assert r["adaptive_rms"] < 0.6  # on speckle the affine model pays under strain (×0.22 at full size)
