"""``dapuzzo measure SESSION``: dense multi-image matching and surface measurement of one frame.

Fully automatic by default (automatic seeds, ROI where the template sees the other cameras'
overlap). While matching, the matched grid nodes go every few seconds to ``<out>.partial`` (a crash-safe log,
kept if the run is interrupted); ``--resume`` continues from it (the nodes it holds are given to the growing as
already matched), ``--restart`` discards it, and a run without either refuses to delete it. At the end it writes
the filtered cloud (PLY or CSV, and a VTK ``.vtp`` beside it with every per-point array), optionally a mesh
(OBJ/VRML) and a JSON of statistics (``--json -``: stdout, nothing else there), with a progress bar over the
stages and the table 6.1 row. Every file is written to a temporary name and renamed when complete; an output that
is an input of the run (calibration, ROI, seeds, images, reference) or another output is refused, and a lock file
refuses a second run on the same output. Without calibration the matching runs unconstrained and the 2-D
correspondences are written as CSV; a calibrated run that yields no 3-D point is an error (exit 3).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("measure", help="dense matching + forward intersection of one frame (thesis ch. 4-6)")
    p.add_argument("session", help="session folder (docs/formats.md)")
    p.add_argument("--frame", type=int, default=None, help="frame number (default: the first)")
    p.add_argument(
        "--frames",
        default=None,
        metavar="A:B",
        help="measure a sequence: frames A to B inclusive (either may be empty), one cloud per frame in the folder "
        "--out (frame_NNNNNN.ply and sequence.json); frames already there are skipped",
    )
    p.add_argument("--every", type=int, default=1, metavar="N", help="with --frames: every N-th frame (default 1)")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="with --frames: a Dask scheduler (tcp://host:8786) or 'serial' (this process); default a local "
        "cluster of --workers processes",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="with --frames: local worker processes (default 2; 0: serial)",
    )
    p.add_argument(
        "--template", default=None, help="template camera (default: the central camera, nearest to the others)"
    )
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
    p.add_argument(
        "--out",
        default=None,
        help="point cloud .ply, .csv or .vtp (default SESSION/measure/frame_NNNNNN.ply); with --frames a folder",
    )
    p.add_argument(
        "--no-vtp", action="store_true", help="do not write the VTK .vtp beside a .ply/.csv cloud (written by default)"
    )
    p.add_argument("--mesh", default=None, help="also write a textured 2.5-D mesh (.obj or .wrl)")
    p.add_argument(
        "--json",
        default=None,
        help="write statistics (points, coverage, statuses, table 6.1 row, timings); '-': stdout, nothing else there",
    )
    again = p.add_mutually_exclusive_group()
    again.add_argument(
        "--resume", action="store_true", help="continue from <out>.partial, the matches an interrupted run kept"
    )
    again.add_argument("--restart", action="store_true", help="discard <out>.partial of an interrupted run")
    p.add_argument(
        "--wallis",
        default="preset",
        metavar="on|off|KEY=VALUE,...",
        help="Wallis prefilter of the images (thesis 7.7.3): on, off, or its parameters (window, b, c, mean_fraction, "
        "std_fraction), e.g. window=31,c=0.8; default: the preset's (on for baseball, as the thesis)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _matches_csv(path: Path, dense) -> Path:
    import pandas as pd

    from dapuzzo_nb.fileio import atomic_write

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
    df = pd.DataFrame(d)
    with atomic_write(path, "w") as f:
        df.to_csv(f, index=False, lineterminator="\n")
    return path


def _session_inputs(files, session, args) -> None:
    """Every file of the session the run reads (never overwritten by an output)."""
    from dapuzzo_nb.acquisition.session import CALIBRATION_FILE

    files.input(session.path / CALIBRATION_FILE, "calibration")
    files.input(session.roi_path, "ROI")
    files.input(session.seeds_path, "seeds")
    for key in ("roi", "seeds"):
        v = getattr(args, key)
        if v not in (None, "auto"):
            files.input(v, key if key == "seeds" else "ROI")
    for cam in session.camera_names:
        for frame in session.frames:
            files.input(session.image_path(cam, frame), f"image of camera {cam!r}, frame {frame}")
    for d, what in ((session.reference_dir, "reference"), (session.truth_dir, "ground truth")):
        if d is not None:
            files.inputs_under(d, what)


def _range(text, option: str):
    """'A,B' → (A, B) floats (None passes through)."""
    if text is None:
        return None
    parts = str(text).split(",")
    try:
        a, b = (float(x) for x in parts)
    except ValueError:
        raise InputError(f"{option} {text!r}: expected two numbers A,B (e.g. 1500,4000)") from None
    if not (np.isfinite(a) and np.isfinite(b) and 0 <= a < b):
        raise InputError(f"{option} {text!r}: expected 0 <= A < B")
    return a, b


def run(args) -> int:
    from dapuzzo_nb.acquisition.session import Session
    from dapuzzo_nb.cli.outputs import RunFiles, emit_json, log_stream
    from dapuzzo_nb.errors import ResultError
    from dapuzzo_nb.imaging.wallis import parse_wallis
    from dapuzzo_nb.matching.dense import MatchingWarning
    from dapuzzo_nb.pipeline import measure_session
    from dapuzzo_nb.progress import StageProgress
    from dapuzzo_nb.surface.mesh import mesh_files

    log = log_stream(args.json)
    if args.frames is not None:
        return _run_sequence(args, log)
    for flag, given in (("--every", args.every != 1), ("--scheduler", args.scheduler), ("--workers", args.workers)):
        if given:
            raise InputError(f"{flag}: only with --frames A:B (a sequence)")
    wallis = "preset" if args.wallis == "preset" else parse_wallis(args.wallis)
    session = Session.open(args.session)
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".ply", ".csv", ".vtp"):
        raise InputError(f"--out {out}: use a .ply, .csv or .vtp file name")
    if args.mesh and Path(args.mesh).suffix.lower() not in (".obj", ".wrl"):
        raise InputError(f"--mesh {args.mesh}: use a .obj or .wrl file name")
    depth_range = _range(args.depth_range, "--depth-range")
    disparity_range = _range(args.disparity_range, "--disparity-range")
    if depth_range is not None and depth_range[0] <= 0:
        raise InputError(f"--depth-range {args.depth_range}: the near depth must be > 0")
    roi = "session" if args.roi is None else ("auto" if args.roi == "auto" else args.roi)
    seeds = "session" if args.seeds is None else ("auto" if args.seeds == "auto" else args.seeds)
    frame = args.frame if args.frame is not None else (session.frames[0] if session.frames else None)
    if out is None:
        out = session.path / "measure" / f"frame_{frame if frame is not None else 0:06d}.ply"
    partial = out.parent / (out.name + ".partial")
    vtp = out.with_suffix(".vtp") if session.calibrated and out.suffix.lower() != ".vtp" and not args.no_vtp else None
    files = RunFiles("measure")
    _session_inputs(files, session, args)
    files.output(out if session.calibrated else out.with_suffix(".csv"), "point cloud")
    files.output(vtp, "VTK point cloud")
    if args.mesh:
        for p in mesh_files(args.mesh):
            files.output(p, "mesh")
    files.output(args.json, "JSON statistics")
    files.output(partial, "partial results")
    files.check()
    with files.locked():
        if partial.exists() and not (args.resume or args.restart):
            raise InputError(
                f"{partial}: the partial results of an interrupted run are kept there; continue it with --resume, "
                "or discard it with --restart"
            )
        if args.resume and not partial.exists():
            print(f"dapuzzo measure: no partial results at {partial}: starting from the beginning", file=sys.stderr)
        # "compiling": only on a cold numba cache (pipeline.precompile); it shows the name while nothing moves
        weights = {"images": 2, "compiling": 1, "seeds": 8, "growing": 70, "filters": 2, "intersection": 8}
        weights["writing"] = 10
        bar = StageProgress(weights, desc="measure", disable=args.quiet)
        try:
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
                    wallis=wallis,
                    partial_path=partial,
                    resume=bool(args.resume),
                    progress=bar.stage,
                    grid_results=False,  # the per-node LSM results are not written: dropped early (peak RSS)
                )
            bar.stage("writing")
            stats = _write_results(args, session, m, out, vtp, log, bar)
        except BaseException:
            bar.close(complete=False)
            raise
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
        if partial.exists():  # the complete result is written: the partial one is not needed any more
            partial.unlink()
        if args.json:
            emit_json(args.json, stats)
    if stats.get("error"):
        raise ResultError(stats["error"])
    return 0


def _run_sequence(args, log) -> int:
    """``--frames A:B``: one cloud per frame into the folder ``--out`` (dapuzzo_nb.pipeline.sequence)."""
    from dapuzzo_nb.acquisition.session import Session
    from dapuzzo_nb.cli.outputs import emit_json
    from dapuzzo_nb.errors import ResultError
    from dapuzzo_nb.fileio import same_file
    from dapuzzo_nb.imaging.wallis import parse_wallis
    from dapuzzo_nb.pipeline.sequence import measure_sequence

    for flag, given in (("--frame", args.frame is not None), ("--mesh", args.mesh)):
        if given:
            raise InputError(f"{flag}: not with --frames (a sequence writes one cloud per frame into --out)")
    if args.out is None:
        raise InputError("--frames: give the clouds' folder with --out DIR")
    out = Path(args.out)
    if out.suffix.lower() in (".ply", ".csv", ".vtp") and not out.is_dir():
        raise InputError(f"--out {out}: with --frames a folder, not a file name")
    if args.json not in (None, "-") and (
        Path(args.json).parent.resolve() == out.resolve() or same_file(args.json, out)
    ):
        raise InputError(f"--json {args.json}: not inside the clouds folder {out}")
    session = Session.open(args.session, incomplete="keep")
    options = {
        "roi": "session" if args.roi is None else args.roi,
        "seeds": "session" if args.seeds is None else args.seeds,
        "min_images": args.min_images,
        "blunders": args.blunders,
        "wallis": "preset" if args.wallis == "preset" else parse_wallis(args.wallis),
    }
    if args.depth_range is not None:
        options["depth_range_mm"] = _range(args.depth_range, "--depth-range")
    if args.disparity_range is not None:
        options["disparity_range_px"] = _range(args.disparity_range, "--disparity-range")
    res = measure_sequence(
        session,
        out_dir=out,
        frames=args.frames,
        every=args.every,
        params=args.preset,
        step=args.step,
        template=args.template,
        scheduler=args.scheduler,
        workers=args.workers,
        resume=not args.restart,
        show_progress=not args.quiet,
        **options,
    )
    d = res.to_dict()
    d["session"] = str(session.path)
    pts = sorted(v["points"] for v in res.written.values())
    secs = sorted(v["time_s"] for v in res.written.values())
    text = f"{len(res.written)} frame(s) measured into {out} ({len(res.skipped)} already there)"
    if pts:
        text += f", median {pts[len(pts) // 2]} points and {secs[len(secs) // 2]:.2f} s per frame ({res.scheduler})"
    print(text, file=log)
    noted = {f: v["messages"] for f, v in sorted(res.written.items()) if v.get("messages")}
    if noted:
        first = next(iter(noted))
        where = f"--json {args.json}" if args.json and args.json != "-" else "--json"
        print(
            f"dapuzzo measure: warning: {len(noted)} of {len(res.written)} frame(s) have messages (all in {where}); "
            f"frame {first}: {noted[first][0]}",
            file=sys.stderr,
        )
    if args.json:
        emit_json(args.json, d)
    if res.errors:
        frames = sorted(res.errors)
        first = res.errors[frames[0]]
        line = f"frames {', '.join(str(f) for f in frames)} failed (the other frames are written): {first}"
        if all(res.error_kinds.get(f) == "result" for f in frames):
            raise ResultError(line)
        raise InputError(line)
    return 0


def _write_results(args, session, m, out: Path, vtp, log, bar) -> dict:
    from dapuzzo_nb.matching.dense import status_summary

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
        "resumed_nodes": m.resumed_nodes,
        "seed_depth_range": list(dense.depth_range_mm) if dense.depth_range_mm is not None else None,
        "restarts": list(dense.restarts),
        "max_sigma0": dense.params.lsm.max_sigma0 if dense.params is not None else None,
        "roi_coverage": dense.coverage(),
        "node_status": status_summary(dense),
        "timings_s": {k: round(v, 3) for k, v in dense.timings_s.items()},
        "messages": list(m.messages),
        "wallis": None if m.wallis is None else m.wallis.to_dict(),
    }
    if not session.calibrated:
        path = _matches_csv(out.with_suffix(".csv"), dense)
        stats["correspondences"] = str(path)
        print(f"{dense.n_points} correspondences (unconstrained, no 3-D) written to {path}", file=log)
        return stats
    if m.cloud is None or len(m.cloud) == 0:
        stats["error"] = (
            f"{session.path}: no 3-D point: {dense.n_points} grid nodes matched (node status "
            f"{', '.join(f'{k} {v}' for k, v in stats['node_status'].items())}); nothing written to {out}"
        )
        return stats
    from dapuzzo_nb.surface import write_point_cloud
    from dapuzzo_nb.surface.stats import precision_columns, precision_rows, precision_text, shift_label

    write_point_cloud(out, m.cloud)
    stats["cloud"] = str(out)
    if vtp is not None:
        bar.stage("writing", 0.4)
        write_point_cloud(vtp, m.cloud)
        stats["cloud_vtp"] = str(vtp)
    # table 6.1 without pandas: the measuring process never imports it (0.3 s of its time)
    rows = precision_rows({shift_label(int(stats["pixel_shift_px"])): m.cloud})
    stats["table_6.1"] = dict(zip(precision_columns(), *rows.values()))
    print(f"{len(m.cloud)} points written to {out}" + (f" (and {vtp})" if vtp is not None else ""), file=log)
    print(precision_text(rows), file=log)
    if args.mesh:
        from dapuzzo_nb.surface import mesh_from_cloud, write_obj, write_vrml

        bar.stage("writing", 0.7)
        colour = session.image(dense.template_name, m.frame, grey=False, dtype=None)
        mesh = mesh_from_cloud(m.cloud, dense.template_name, texture_image=colour)
        mp = Path(args.mesh)
        (write_obj if mp.suffix.lower() == ".obj" else write_vrml)(mp, mesh)
        stats["mesh"] = str(mp)
        print(f"mesh written to {mp}", file=log)
    return stats


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
