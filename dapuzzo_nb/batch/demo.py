"""``make demo``: thesis chapter 6 on the embedded synthetic data, start to finish.

synthesize (validation triplet, random-pattern projection) → measure at pixel shifts 1, 2, 3, 4, 6, 8
→ compare with the CMM profiles → report, all in ``demo_output/``; prints tables 6.1–6.4 beside the
thesis's numbers. Run again, it reuses what is already there (delete the folder for a cold run).

    python -m dapuzzo_nb.batch.demo [OUT] [--scale S] [--steps 1,2,3,4,6,8]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import DapuzzoError


def _session(out: Path, scale: float, seed: int) -> Path:
    from dapuzzo_nb.synth import write_dummy_head_session

    session = out / "session"
    if (session / "calibration.toml").exists() and (session / "reference" / "cmm_profiles.csv").exists():
        print(f"session: reusing {session}")
        return session
    t0 = time.perf_counter()
    write_dummy_head_session(session, rig="validation-triplet", seed=seed, projection=True, scale=scale)
    print(f"session: rendered the validation triplet into {session} in {time.perf_counter() - t0:.1f} s")
    return session


def _previews(session: Path, out: Path, result) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dapuzzo_nb.acquisition.session import Session

    s = Session.open(session)
    fig, axes = plt.subplots(1, len(s.camera_names), figsize=(4 * len(s.camera_names), 3.2))
    for ax, name in zip(np.atleast_1d(axes), s.camera_names):
        ax.imshow(s.image(name, s.frames[0]), cmap="gray", vmin=0, vmax=255)
        ax.set_title(name)
        ax.axis("off")
    fig.suptitle("Synthetic dummy head, validation triplet (thesis fig. 6.5)")
    paths = [out / "images.png"]
    fig.savefig(paths[0], dpi=80, bbox_inches="tight")
    plt.close(fig)
    try:
        from dapuzzo_nb.viz.pointcloud import plot_clouds

        img = plot_clouds(result.clouds, screenshot=str(out / "clouds.png"))
        if img is not None or (out / "clouds.png").exists():
            paths.append(out / "clouds.png")
    except Exception as exc:  # rendering is a convenience: never fail the demo on it
        print(f"(no 3-D preview: {exc})")
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dapuzzo_nb.batch.demo", description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default="demo_output")
    ap.add_argument("--scale", type=float, default=1.0, help="image size factor of the synthetic rig (1 = 640x480)")
    ap.add_argument("--steps", default="1,2,3,4,6,8", help="pixel shifts (thesis table 6.1)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    try:
        from dapuzzo_nb.batch.chapter6 import run_chapter6, thesis_beside
        from dapuzzo_nb.viz.report import write_report

        session = _session(out, args.scale, args.seed)
        steps = [int(s) for s in args.steps.split(",") if s.strip()]
        result = run_chapter6(session, out / "chapter6", steps=steps)
        pd.set_option("display.width", 200)
        pd.set_option("display.max_columns", 30)
        pd.set_option("display.precision", 3)
        titles = {
            "6.1": "Table 6.1 theoretical precision of the point clouds [mm]",
            "6.2": "Table 6.2 distance reference data to measured data [mm]",
            "6.3": "Table 6.3 absolute distance of the measured surface to the reference [mm]",
            "6.4": "Table 6.4 clouds at coarser pixel shifts against the finest [mm]",
        }
        for name, title in titles.items():
            if name in result.tables:
                print(f"\n{title} (ours | thesis)")
                print(thesis_beside(name, result.tables[name]).to_string())
        print("\nSection 6.5 consistency [mm]")
        print(result.tables["consistency"].to_string())
        if "truth" in result.tables:
            print("\nAgainst the analytic ground-truth surface (synthetic lab only)")
            print(result.tables["truth"].to_string())
        previews = _previews(session, out, result)
        finest = next(iter(result.clouds.values()))
        report = write_report(
            out / "report.html",
            result.comparison,
            title="Thesis chapter 6 on the synthetic dummy head",
            tables={titles.get(k, k): v for k, v in result.tables.items()},
            consistency=result.tables["consistency"],
            cloud_xyz=finest.xyz,
        )
        print(f"\nwrote {report}, {', '.join(str(p) for p in previews)}, clouds in {out / 'chapter6'}")
        print(f"demo finished in {time.perf_counter() - t_start:.1f} s")
    except DapuzzoError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    return 0


if __name__ == "__main__":
    sys.exit(main())
