"""Issue 15's LSM targets on every texture of bench/lsm.py, the hold-outs marked: one table, the counts met.

    python bench/lsm_textures.py --json bench/out/lsm_textures.json [--textures all] [--repeats 5]
                                 [--strain 0.02 --rotation-deg 3] [--points 20000]

Runs ``bench/lsm.py`` (ours and OpenCV's LK timed in rounds, in one process per texture pair) for each texture and
reads its ratios: the adaptive LSM's speed and RMS against LK-13 on the points both accepted. Targets (issue 15):
on pure translation RMS ≤ 1 × LK and speed ≥ 0.2 × LK; under strain and rotation (``--strain``) RMS ≤ 0.6 × LK.
``HOLD_OUT`` are the textures the adaptive selection's choices were not made on (docs/performance.md, "Adaptive LSM
on textures it was not developed on").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
HOLD_OUT = ("speckle-sparse", "moon", "immunohistochemistry", "cell", "retina", "hubble_deep_field")
SPEED_MIN = 0.2
RMS_MAX_TRANSLATION = 1.0
RMS_MAX_STRAIN = 0.6


def _lsm_bench():
    spec = importlib.util.spec_from_file_location("bench_lsm", HERE / "lsm.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(textures, *, repeats=5, points=20000, size=512, strain=0.0, rotation_deg=0.0) -> dict:
    """Per texture: adaptive and eight-parameter speed and RMS ratios against LK-13, and the targets met."""
    lsm = _lsm_bench()
    strained = strain != 0.0 or rotation_deg != 0.0
    rows = {}
    for tex in textures:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "lsm.json"
            argv = ["--json", str(out), "--texture", tex, "--repeats", str(repeats), "--points", str(points)]
            argv += ["--size", str(size), "--strain", str(strain), "--rotation-deg", str(rotation_deg), "--no-ecc"]
            lsm.main(argv)
            d = json.loads(out.read_text())
        ad = d["ratios"]["lsm_bilinear_8p_13_adaptive/opencv_lk_13"]
        e8 = d["ratios"]["lsm_bilinear_8p_13/opencv_lk_13"]
        row = {
            "hold_out": tex in HOLD_OUT,
            "adaptive_speed": round(ad["speed"], 3),
            "adaptive_rms": round(ad["rms"], 3),
            "p8_speed": round(e8["speed"], 3),
            "p8_rms": round(e8["rms"], 3),
            "lk13_rms_px": d["results"]["opencv_lk_13"]["rms_px"],
            "load_average": d["meta"]["load_average"],
        }
        if strained:
            row["rms_ok"] = ad["rms"] <= RMS_MAX_STRAIN
        else:
            row["rms_ok"] = ad["rms"] <= RMS_MAX_TRANSLATION
            row["speed_ok"] = ad["speed"] >= SPEED_MIN
        rows[tex] = row
    summary = {
        "textures": len(rows),
        "rms_met": sum(r["rms_ok"] for r in rows.values()),
        "rms_met_hold_out": sum(r["rms_ok"] for r in rows.values() if r["hold_out"]),
        "hold_out": sum(r["hold_out"] for r in rows.values()),
    }
    if not strained:
        summary["speed_met"] = sum(r["speed_ok"] for r in rows.values())
        summary["speed_met_hold_out"] = sum(r["speed_ok"] for r in rows.values() if r["hold_out"])
    return {
        "meta": dict(
            repeats=repeats,
            points=points,
            size=size,
            strain=strain,
            rotation_deg=rotation_deg,
            cpu_count=os.cpu_count(),
            targets=dict(speed_min=SPEED_MIN, rms_max=RMS_MAX_STRAIN if strained else RMS_MAX_TRANSLATION),
        ),
        "rows": rows,
        "summary": summary,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--textures", default="all", help="comma-separated names of bench/lsm.py, or 'all'")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--strain", type=float, default=0.0)
    ap.add_argument("--rotation-deg", type=float, default=0.0)
    a = ap.parse_args(argv)
    known = _lsm_bench().TEXTURES
    textures = list(known) if a.textures == "all" else [t.strip() for t in a.textures.split(",") if t.strip()]
    unknown = [t for t in textures if t not in known]
    if unknown:
        raise SystemExit(f"--textures: unknown {', '.join(unknown)}; known: {', '.join(known)}")
    doc = run(textures, repeats=a.repeats, points=a.points, size=a.size, strain=a.strain, rotation_deg=a.rotation_deg)
    print(f"{'texture':24s} {'adaptive speed':>15s} {'adaptive RMS':>13s} {'8p speed':>9s} {'8p RMS':>7s}")
    for tex, r in doc["rows"].items():
        mark = " (hold-out)" if r["hold_out"] else ""
        print(
            f"{tex + mark:24s} {r['adaptive_speed']:15.3f} {r['adaptive_rms']:13.3f} {r['p8_speed']:9.3f} "
            f"{r['p8_rms']:7.3f}"
        )
    s = doc["summary"]
    line = f"RMS target met on {s['rms_met']} of {s['textures']} ({s['rms_met_hold_out']} of {s['hold_out']} hold-outs)"
    if "speed_met" in s:
        line += f"; speed target met on {s['speed_met']} of {s['textures']} ({s['speed_met_hold_out']} hold-outs)"
    print(line)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
