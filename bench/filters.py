"""Trajectory filters against known labels (docs/trajectory_filters.md): recall and correct point-frames removed.

    python bench/filters.py [--sets head,arm,...] [--seeds 3] [--velocity-model median|linear] [--method neighbours]
                            [--tracked DIR ...] [--json OUT.json]

Synthetic sets (``dapuzzo_nb.synth.trajectories``; 10 % of the trajectories of >= 6 frames get one injected error,
``synth.false_tracks.inject_errors``), each over ``--seeds`` seeds (set seed s, injection seed 100 + s; the
further sets 10 + s and 200 + s):

- ``head``, ``arm``: the sets the filters were tuned on (1500 trajectories, 30 / 40 frames);
- ``head3x``, ``head_slow_noisy``, ``arm2x_lossy``: the head 3x faster, at half the speed with twice the noise and
  drift, the arm 2x faster with 6 % of the trajectories lost per frame;
- ``arm_thin_fastbend``, ``head_lossy_spread``, ``arm_half_scale``: the further sets of the docs (a thinner arm
  bending faster, a lossy head with a wider per-trajectory noise spread, an arm at half the scale and 1.5x speed).
- ``head_dense_2x``, ``arm_long``, ``arm_sparse`` (seeds 30 + s, injection 400 + s; defined before any result on
  them, for the onset dating of the window test's cuts): a denser head at 2x speed with more noise and drift and
  2 % losses, a longer arm with a slower, wider swing and less noise, a sparse arm (600 trajectories).

Per set: recall (false point-frames removed) overall and per error kind, precision (false among the removed),
correct point-frames removed, split into
input trajectories shorter than min frame (removed by design: the thesis's min-frame rule drops them whatever their
truth), rows of injected trajectories, rows of clean ones; and the correct rows removed by the filters' decisions
(all but the first part).
``--tracked DIR``: also a trajectory table written by ``dapuzzo track`` of a synthetic sequence with truth
(``DIR/truth``; the table is DIR's ``track.parquet`` or ``--table``): the share of its rows each filter removes
and the median 3-D error of the removed and the kept rows (no labels there: the truth judges).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.synth.false_tracks import inject_errors, removal_scores
from dapuzzo_nb.synth.trajectories import ArmMotion, TrackingNoise, arm_trajectories, head_trajectories
from dapuzzo_nb.tracking.filters import UniformityFilterOptions, filter_trajectories

THIN_ARM = ArmMotion(upper_radius_mm=35.0, fore_radius_mm=28.0, beta_amp=1.6, beta_period=20.0, alpha_amp=0.9)
LONG_ARM = ArmMotion(
    upper_length_mm=350.0, fore_length_mm=320.0, beta_amp=1.0, beta_period=35.0, alpha_amp=0.5, sway_mm=40.0
)

#: name → (set of seed s, injection seed)
SETS = {
    "head": lambda s: (head_trajectories(30, 1500, seed=s), 100 + s),
    "arm": lambda s: (arm_trajectories(40, 1500, seed=s), 100 + s),
    "head3x": lambda s: (head_trajectories(30, 1500, speed=3.0, seed=s), 100 + s),
    "head_slow_noisy": lambda s: (
        head_trajectories(30, 1500, speed=0.5, noise=TrackingNoise(sigma_px=0.2, drift_px=0.06), seed=s),
        100 + s,
    ),
    "arm2x_lossy": lambda s: (
        arm_trajectories(40, 1500, speed=2.0, noise=TrackingNoise(loss_per_frame=0.06), seed=s),
        100 + s,
    ),
    "arm_thin_fastbend": lambda s: (
        arm_trajectories(32, 1200, motion=THIN_ARM, noise=TrackingNoise(sigma_px=0.15, depth_factor=3.0), seed=10 + s),
        200 + s,
    ),
    "head_lossy_spread": lambda s: (
        head_trajectories(24, 1500, speed=1.5, noise=TrackingNoise(loss_per_frame=0.05, sigma_spread=2.0), seed=10 + s),
        200 + s,
    ),
    "arm_half_scale": lambda s: (arm_trajectories(30, 1000, scale=0.5, speed=1.5, seed=10 + s), 200 + s),
    "head_dense_2x": lambda s: (
        head_trajectories(
            20, 2500, speed=2.0, noise=TrackingNoise(sigma_px=0.12, drift_px=0.04, loss_per_frame=0.02), seed=30 + s
        ),
        400 + s,
    ),
    "arm_long": lambda s: (
        arm_trajectories(36, 1800, motion=LONG_ARM, noise=TrackingNoise(sigma_px=0.08, depth_factor=2.5), seed=30 + s),
        400 + s,
    ),
    "arm_sparse": lambda s: (arm_trajectories(30, 600, speed=1.2, seed=30 + s), 400 + s),
}

CORRECT_PARTS = (
    "correct: input shorter than min frame",
    "correct: in injected trajectories",
    "correct: in clean trajectories",
)


def score_set(name: str, seeds: int, uniformity: UniformityFilterOptions) -> dict:
    """Recall and correct point-frames removed of one synthetic set, summed over the seeds."""
    agg: dict[str, list[int]] = {}
    t0 = time.process_time()
    for s in range(seeds):
        st, inj_seed = SETS[name](s)
        inj = inject_errors(st, fraction=0.1, seed=inj_seed)
        res = filter_trajectories(inj.table, uniformity=uniformity)
        for key, row in removal_scores(res.removed, inj).iterrows():
            a = agg.setdefault(str(key), [0, 0])
            a[0] += int(row["n"])
            a[1] += int(row["removed"])
    frac = {k: (v[1] / v[0] if v[0] else float("nan")) for k, v in agg.items()}
    n_correct = agg["correct"][0]
    return {
        "recall": frac["false (all kinds)"],
        "recall_by_kind": {k: frac[k] for k in ("jump", "slip", "frozen", "erratic") if k in frac},
        "correct_removed": frac["correct"],
        "correct_removed_parts": {k.split(": ")[1]: agg[k][1] / n_correct for k in CORRECT_PARTS},
        "correct_removed_by_decisions": sum(agg[k][1] for k in CORRECT_PARTS[1:]) / n_correct,
        "precision": agg["false (all kinds)"][1] / max(agg["false (all kinds)"][1] + agg["correct"][1], 1),
        "seeds": seeds,
        "cpu_s": round(time.process_time() - t0, 2),
    }


def score_tracked(folder: Path, table_path: Path, uniformity: UniformityFilterOptions, template: str) -> dict:
    """Share of the rows of a tracked table each filter removes, and the median error of removed and kept rows."""
    from dapuzzo_nb.synth.tracking_truth import tracking_errors

    tab = pd.read_parquet(table_path)
    res = filter_trajectories(tab, uniformity=uniformity)
    n = int((res.table["status"] == 0).sum()) if "status" in res.table.columns else len(res.table)
    by = Counter(S.status_name(int(c)) for c in res.row_status[res.removed])
    err = tracking_errors(tab, folder, template).set_index(["point_id", "frame"])["error_mm"]
    ft = res.table
    tracked = ft["status"].to_numpy() == 0 if "status" in ft.columns else np.ones(len(ft), bool)
    key = lambda m: pd.MultiIndex.from_frame(ft.loc[m, ["point_id", "frame"]])  # noqa: E731
    removed_err = err.reindex(key(res.removed)).to_numpy()
    kept_err = err.reindex(key(tracked & ~res.removed)).to_numpy()
    return {
        "rows": n,
        "removed": float(res.removed.sum() / n),
        "removed_by": {k: v / n for k, v in sorted(by.items())},
        "median_error_removed_mm": float(np.nanmedian(removed_err)) if len(removed_err) else float("nan"),
        "median_error_kept_mm": float(np.nanmedian(kept_err)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS), help="comma-separated names (default: all)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--velocity-model", default="median", choices=["median", "linear"])
    ap.add_argument("--method", default="neighbours", choices=["neighbours", "grid"])
    ap.add_argument("--tracked", action="append", default=[], metavar="DIR", help="a tracked synthetic sequence")
    ap.add_argument("--table", action="append", default=[], help="its trajectory table (default DIR/track.parquet)")
    ap.add_argument("--template", default="centre")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    names = [s for s in a.sets.split(",") if s]
    unknown = [s for s in names if s not in SETS]
    if unknown:
        ap.error(f"unknown sets {unknown}; known: {', '.join(SETS)}")
    extra = {"velocity_model": a.velocity_model} if a.method == "neighbours" else {}
    uni = UniformityFilterOptions(method=a.method, **extra)
    out: dict = {"method": a.method, "velocity_model": a.velocity_model if extra else None, "sets": {}, "tracked": {}}
    for name in names:
        r = score_set(name, a.seeds, uni)
        out["sets"][name] = r
        kinds = " ".join(f"{k} {100 * v:.1f}" for k, v in r["recall_by_kind"].items())
        parts = " / ".join(f"{100 * v:.2f}" for v in r["correct_removed_parts"].values())
        print(
            f"{name:18s} recall {100 * r['recall']:.1f} % ({kinds})  correct removed {100 * r['correct_removed']:.2f} %"
            f" (short input / injected / clean: {parts}; by the filters' decisions"
            f" {100 * r['correct_removed_by_decisions']:.2f} %)  precision {r['precision']:.3f}  cpu {r['cpu_s']} s",
            flush=True,
        )
    tables = a.table + [None] * (len(a.tracked) - len(a.table))
    for folder, table in zip(a.tracked, tables):
        d = Path(folder)
        r = score_tracked(d, Path(table) if table else d / "track.parquet", uni, a.template)
        out["tracked"][str(d)] = r
        by = ", ".join(f"{k} {100 * v:.2f}" for k, v in r["removed_by"].items())
        print(
            f"{d.name}: removed {100 * r['removed']:.2f} % of {r['rows']} rows ({by}); median error removed "
            f"{r['median_error_removed_mm']:.3f} mm, kept {r['median_error_kept_mm']:.3f} mm",
            flush=True,
        )
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
