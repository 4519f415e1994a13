"""``dapuzzo measure SESSION``: dense multi-image matching and surface measurement of one frame.

Fully automatic by default (automatic seeds, ROI where the template sees the other cameras'
overlap); while matching, the matched grid nodes go every few seconds to ``<out>.partial`` (kept if the run is
interrupted); at the end it writes the filtered cloud (PLY/CSV), optionally a mesh (OBJ/VRML) and a JSON of
statistics, prints a progress bar and the table 6.1 row. Without calibration the matching runs unconstrained and the 2-D
correspondences are written as CSV.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("measure", help="dense matching + forward intersection of one frame (thesis ch. 4-6)")
    p.add_argument("session", help="session folder (docs/formats.md)")
    p.add_argument("--frame", type=int, default=None, help="frame number (default: the first)")
    p.add_argument("--template", default=None, help="template camera (default: the middle camera)")
    p.add_argument(
        "--preset", default="dummy", help="table C.1 parameter set: max, naoko, naomi, dummy, walking, baseball"
    )
    p.add_argument("--step", type=int, default=None, help="pixel shift [px] (default: the preset's)")
    p.add_argument(
        "--roi", default=None, help="roi.json (default: the session's, else automatic); 'auto' forces automatic"
    )
    p.add_argument(
        "--seeds", default=None, help="seeds.json or 'auto' (default: the session's seeds.json, else automatic)"
    )
    p.add_argument(
        "--min-images", type=int, default=1, help="search images a point must be matched in (default 1: two rays)"
    )
    p.add_argument(
        "--depth-range",
        default=None,
        metavar="NEAR,FAR",
        help="depths along the template camera's viewing direction (units of the calibration) where the seeds are "
        "searched (default: every depth at which the cameras overlap)",
    )
    p.add_argument(
        "--disparity-range",
        default=None,
        metavar="MIN,MAX",
        help="the same as a disparity range [px] (for a rectified pair |u_template - u_search|)",
    )
    p.add_argument(
        "--blunders",
        default="relative",
        choices=["relative", "thesis", "off"],
        help="blunder rule of the forward intersection: relative to the point set (default, scale-free), 'thesis' "
        "(sigma > 1.5 mm, the dummy-head tables) or off",
    )
    p.add_argument("--out", default=None, help="point cloud .ply or .csv (default SESSION/measure/frame_NNNNNN.ply)")
    p.add_argument("--mesh", default=None, help="also write a textured 2.5-D mesh (.obj or .wrl)")
    p.add_argument("--json", default=None, help="write statistics (points, coverage, statuses, table 6.1 row, timings)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _matches_csv(path: Path, dense) -> Path:
    import pandas as pd

    d = {
        "u_" + dense.template_name: dense.template_points[:, 0],
        "v_" + dense.template_name: dense.template_points[:, 1],
    }
    for j, name in enumerate(dense.search_names):
        r = dense.multi.per_image[j]
        d["u_" + name] = r.points[:, 0]
        d["v_" + name] = r.points[:, 1]
        d["sigma_u_" + name] = r.sigma_xy[:, 0]
        d["sigma_v_" + name] = r.sigma_xy[:, 1]
        d["status_" + name] = r.status
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(d).to_csv(path, index=False)
    return path


def _range(text, option: str):
    """'A,B' → (A, B) floats (None passes through)."""
    if text is None:
        return None
    parts = str(text).split(",")
    try:
        a, b = (float(x) for x in parts)
    except ValueError:
        raise ValueError(f"{option} {text!r}: expected two numbers A,B (e.g. 1500,4000)") from None
    if not (np.isfinite(a) and np.isfinite(b) and 0 <= a < b):
        raise ValueError(f"{option} {text!r}: expected 0 <= A < B")
    return a, b


def run(args) -> int:
    from dapuzzo_nb.acquisition.session import Session
    from dapuzzo_nb.matching.dense import MatchingWarning, status_summary
    from dapuzzo_nb.pipeline import measure_session
    from dapuzzo_nb.viz.progress import progress

    session = Session.open(args.session)
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".ply", ".csv"):
        raise ValueError(f"--out {out}: use a .ply or .csv file name")
    if args.mesh and Path(args.mesh).suffix.lower() not in (".obj", ".wrl"):
        raise ValueError(f"--mesh {args.mesh}: use a .obj or .wrl file name")
    depth_range = _range(args.depth_range, "--depth-range")
    disparity_range = _range(args.disparity_range, "--disparity-range")
    if depth_range is not None and depth_range[0] <= 0:
        raise ValueError(f"--depth-range {args.depth_range}: the near depth must be > 0")
    roi = "session" if args.roi is None else ("auto" if args.roi == "auto" else args.roi)
    seeds = "session" if args.seeds is None else ("auto" if args.seeds == "auto" else args.seeds)
    bar = progress(total=100, desc="matching", disable=args.quiet)
    state = {"done": 0}

    def callback(fraction):
        pct = int(round(100 * fraction))
        if pct > state["done"]:
            bar.update(pct - state["done"])
            state["done"] = pct

    frame = args.frame if args.frame is not None else (session.frames[0] if session.frames else None)
    if out is None:
        out = session.path / "measure" / f"frame_{frame if frame is not None else 0:06d}.ply"
    partial = out.parent / (out.name + ".partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MatchingWarning)
        m = measure_session(
            session,
            frame=args.frame,
            template=args.template,
            params=args.preset,
            step=args.step,
            roi=roi,
            seeds=seeds,
            min_images=args.min_images,
            depth_range_mm=depth_range,
            disparity_range_px=disparity_range,
            blunders=args.blunders,
            callback=callback,
            partial_path=partial,
        )
    if state["done"] < 100:
        bar.update(100 - state["done"])
    bar.close()
    seen = set()
    for w in caught:
        text = str(w.message)
        if issubclass(w.category, MatchingWarning) and text not in seen:
            seen.add(text)
            print(f"dapuzzo measure: warning: {text}", file=sys.stderr)
    for text in m.messages:
        if text not in seen:
            seen.add(text)
            print(f"dapuzzo measure: warning: {text}", file=sys.stderr)
    dense = m.dense
    stats = {
        "session": str(session.path),
        "frame": m.frame,
        "template": dense.template_name,
        "search": list(dense.search_names),
        "preset": args.preset,
        "pixel_shift_px": int(dense.grid.grid_u[1] - dense.grid.grid_u[0]) if len(dense.grid.grid_u) > 1 else None,
        "constrained": dense.constrained,
        "seeds": {"mode": dense.seeds.mode, "given": len(dense.seeds), "accepted": int(dense.seeds.accepted.sum())},
        "matched_points": dense.n_points,
        "seed_depth_range": list(dense.depth_range_mm) if dense.depth_range_mm is not None else None,
        "restarts": list(dense.restarts),
        "max_sigma0": dense.params.lsm.max_sigma0 if dense.params is not None else None,
        "roi_coverage": dense.coverage(),
        "node_status": status_summary(dense),
        "timings_s": {k: round(v, 3) for k, v in dense.timings_s.items()},
        "messages": list(m.messages),
    }
    if m.cloud is None:
        path = _matches_csv(out.with_suffix(".csv"), dense)
        print(f"{dense.n_points} correspondences (unconstrained, no 3-D) written to {path}")
    else:
        from dapuzzo_nb.surface import precision_table, write_point_cloud

        out.parent.mkdir(parents=True, exist_ok=True)
        write_point_cloud(out, m.cloud)
        from dapuzzo_nb.batch.chapter6 import shift_label

        table = precision_table({shift_label(int(stats["pixel_shift_px"])): m.cloud})
        stats["table_6.1"] = {k: (v.item() if hasattr(v, "item") else v) for k, v in table.iloc[0].items()}
        stats["cloud"] = str(out)
        print(f"{len(m.cloud)} points written to {out}")
        print(table.to_string())
        if args.mesh:
            from dapuzzo_nb.surface import mesh_from_cloud, write_obj, write_vrml

            colour = session.image(dense.template_name, m.frame, grey=False, dtype=None)
            mesh = mesh_from_cloud(m.cloud, dense.template_name, texture_image=colour)
            mp = Path(args.mesh)
            mp.parent.mkdir(parents=True, exist_ok=True)
            (write_obj if mp.suffix.lower() == ".obj" else write_vrml)(mp, mesh)
            stats["mesh"] = str(mp)
            print(f"mesh written to {mp}")
    if partial.exists():  # the complete result is written: drop the partial one
        partial.unlink()
    if args.json:
        jp = Path(args.json)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps(stats, indent=1, default=_json_default) + "\n", encoding="utf-8")
    return 0


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
