"""``dapuzzo keypoints TRAJECTORIES --keypoints SET.json --out FILE``: key-point tracking (thesis 7.3) and export.

The key-point set (JSON: names, placed definitions with frame and position or point_id, cube sizes,
connections; see docs/trajectory_filters.md) is tracked forward and backward through the trajectory table;
the key-point trajectories are written as TRC (OpenSim), C3D or Parquet (by the suffix of ``--out``).
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "keypoints",
        help="track key-points in a trajectory table and export them (TRC, C3D, Parquet; thesis 7.3)",
        description="Track the key-points of a JSON set through a trajectory table (forward and backward from the "
        "frame where each is placed) and write their trajectories.",
    )
    p.add_argument("trajectories", help="trajectory table, .parquet or .csv (usually filtered: dapuzzo filter)")
    p.add_argument("--keypoints", required=True, metavar="SET.json", help="key-point set (JSON)")
    p.add_argument("--out", required=True, help="key-point trajectories: .trc, .c3d or .parquet")
    p.add_argument("--frame-rate", type=float, default=None, metavar="HZ", help="frame rate (default: the table's)")
    p.add_argument("--size", type=float, default=None, help="cube size for key-points without one [table units]")
    p.add_argument("--y-up", action="store_true", help="TRC: write OpenSim's Y-up axes (X, Z, -Y)")
    p.add_argument("--json", default=None, metavar="FILE", help="summary as JSON ('-': stdout, nothing else there)")
    p.set_defaults(func=run)


def run(args) -> int:

    from dapuzzo_nb.cli.filter import _same_file
    from dapuzzo_nb.cli.outputs import RunFiles
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.tracking.export import EXPORT_FORMATS

    src, out, setp = Path(args.trajectories), Path(args.out), Path(args.keypoints)
    jp = Path(args.json) if args.json and args.json != "-" else None
    files = RunFiles("keypoints")
    files.input(src, "trajectory table")
    files.input(setp, "key-point set")
    files.output(out, "key-point trajectories")
    files.output(args.json, "JSON summary")
    files.check()
    if out.suffix.lower() not in EXPORT_FORMATS:
        raise InputError(f"{out}: unknown key-point format {out.suffix!r} (use {', '.join(EXPORT_FORMATS)})")
    for path, what in ((out, "output"), (jp, "JSON report")):
        if path is None:
            continue
        if _same_file(path, src) or _same_file(path, setp):
            raise InputError(f"{path}: the {what} would overwrite an input")
        if not path.parent.is_dir():
            raise InputError(f"{path}: the folder of the {what} does not exist")
    with files.locked():
        return _run(args, src, out, setp, jp)


def _run(args, src, out, setp, jp) -> int:
    from dataclasses import replace

    from dapuzzo_nb.cli.outputs import emit_json
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.status import OK, status_counts
    from dapuzzo_nb.tracking import table as T
    from dapuzzo_nb.tracking.export import write_keypoints
    from dapuzzo_nb.tracking.keypoints import KeyPointSet, track_keypoints

    kset = KeyPointSet.load(setp)
    if args.size is not None:
        if not args.size > 0:
            raise InputError(f"--size must be > 0, got {args.size}")
        kset = replace(kset, size=args.size)
    table = T.read_table(src)
    meta = T.read_metadata(src)
    rate = args.frame_rate if args.frame_rate is not None else meta.get("frame_rate_hz")
    if args.frame_rate is not None and not args.frame_rate > 0:
        raise InputError(f"--frame-rate must be > 0, got {args.frame_rate}")
    if out.suffix.lower() in (".trc", ".c3d") and rate is None:
        raise InputError(
            f"{src}: the table has no frame rate (metadata frame_rate_hz); give --frame-rate for {out.suffix}"
        )
    try:
        kp = track_keypoints(table, kset, frame_rate_hz=rate, name=str(src))
    except InputError as e:
        msg = str(e)
        raise InputError(msg if str(src) in msg or str(setp) in msg else f"{src} with {setp}: {msg}") from None
    write_keypoints(out, kp, frame_rate_hz=rate, units=meta.get("units", kset.units), keypoint_set=kset, y_up=args.y_up)
    per = []
    for name, g in kp.groupby("keypoint", sort=False):
        ok = g["status"].to_numpy() == OK
        fr = g["frame"].to_numpy()[ok]
        per.append(
            {
                "keypoint": name,
                "frames_tracked": int(ok.sum()),
                "first_frame": int(fr.min()) if ok.any() else None,
                "last_frame": int(fr.max()) if ok.any() else None,
                "status": status_counts(g["status"].to_numpy()),
            }
        )
    report = {"input": str(src), "keypoints": str(setp), "output": str(out), "frame_rate_hz": rate, "per_keypoint": per}
    to_stdout = args.json == "-"
    log = sys.stderr if to_stdout else sys.stdout
    frames = kp["frame"].nunique()
    for r in per:
        span = f"frames {r['first_frame']}..{r['last_frame']}" if r["frames_tracked"] else "never tracked"
        print(f"  {r['keypoint']:<16} {r['frames_tracked']:>5}/{frames} frames, {span}", file=log)
    print(f"wrote {out}", file=log)
    if args.json:
        emit_json(args.json, report)
        if not to_stdout:
            print(f"wrote {jp}", file=log)
    return 0
