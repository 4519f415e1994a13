"""``dapuzzo filter TRAJECTORIES --out FILTERED``: the trajectory filters of thesis 7.2.2 / 7.5.4.

Reads a Parquet or CSV table with ``point_id, frame, X, Y, Z`` (other columns are carried along), runs the
velocity/acceleration filter and the uniformity filter, and writes the same columns without the removed
point-frames (with a ``status`` column, a cut trajectory ends with one row holding the filter's status, as
the trajectory-table schema asks). Thresholds not given are derived from the data; they are printed and
written to the JSON report with the statistics they come from (docs/trajectory_filters.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

UNIFORMITY_FIELDS = ("voxel_size", "min_density", "min_velocity", "max_difference_pct", "max_angle_deg")


def register(sub) -> None:
    p = sub.add_parser(
        "filter",
        help="remove false trajectories and false parts (velocity/acceleration and uniformity filters, thesis 7.2.2)",
        description="Filter a trajectory table (thesis 7.2.2, 7.5.4). Without thresholds both filters run with "
        "thresholds derived from the data (printed and in the JSON).",
    )
    p.add_argument("trajectories", help="trajectory table, .parquet or .csv, with point_id, frame, X, Y, Z")
    p.add_argument("--out", required=True, help="filtered table (.parquet or .csv; the input's columns)")
    p.add_argument("--min-frames", type=int, default=3, help="minimal trajectory length [frames] (default 3)")
    p.add_argument("--max-velocity", type=float, default=None, metavar="V", help="[table units / frame]")
    p.add_argument("--max-acceleration", type=float, default=None, metavar="A", help="[table units / frame²]")
    p.add_argument(
        "--uniformity",
        default=None,
        metavar="VOXEL,MIN_DENSITY,MIN_VELOCITY,MAX_DIFF_PCT,MAX_ANGLE_DEG",
        help="uniformity parameters; an empty field is derived from the data (e.g. '20,10,,30,25')",
    )
    p.add_argument(
        "--uniformity-method",
        choices=["neighbours", "grid"],
        default="neighbours",
        help="'neighbours' (default: the neighbours' local velocity and a noise test, a variant) or 'grid' (the "
        "thesis's fig. 7.12)",
    )
    p.add_argument(
        "--drift-window",
        type=int,
        default=8,
        metavar="FRAMES",
        help="neighbours: the window test for slow slips over this many frames (0: off; default 8)",
    )
    p.add_argument(
        "--support",
        type=int,
        default=2,
        metavar="N",
        help="neighbours: a trajectory moving like N of its neighbours is not cut (0: off; default 2)",
    )
    p.add_argument(
        "--velocity-model",
        choices=["median", "linear"],
        default="median",
        help="neighbours: the local velocity of the per-frame noise test, the neighbours' median (default) or a "
        "robust linear model in the tangent plane (more sensitive; docs/trajectory_filters.md)",
    )
    p.add_argument("--no-velocity-filter", action="store_true", help="skip the velocity/acceleration filter")
    p.add_argument("--no-uniformity-filter", action="store_true", help="skip the uniformity filter")
    p.add_argument(
        "--cuts", default=None, metavar="CSV", help="write every cut (point, frame, reason, value, threshold)"
    )
    p.add_argument("--json", default=None, metavar="FILE", help="report as JSON ('-': stdout, nothing else there)")
    p.set_defaults(func=run)


def _uniformity(text: str | None) -> dict:
    from dapuzzo_nb.errors import InputError

    if text is None:
        return {}
    parts = [t.strip() for t in text.split(",")]
    if len(parts) != len(UNIFORMITY_FIELDS):
        raise InputError(
            f"--uniformity needs {len(UNIFORMITY_FIELDS)} comma-separated values ({','.join(UNIFORMITY_FIELDS)}), "
            f"got {len(parts)}"
        )
    out = {}
    for name, t in zip(UNIFORMITY_FIELDS, parts):
        if t == "":
            continue
        try:
            out[name] = float(t)
        except ValueError:
            raise InputError(f"--uniformity: {name} must be a number, got {t!r}") from None
    return out


def _same_file(a: Path, b: Path) -> bool:
    from dapuzzo_nb.fileio import same_file

    return same_file(a, b)


def run(args) -> int:
    from dapuzzo_nb.cli.outputs import RunFiles
    from dapuzzo_nb.errors import InputError

    src, out = Path(args.trajectories), Path(args.out)
    files = RunFiles("filter")
    files.input(src, "trajectory table")
    files.output(out, "filtered table")
    files.output(args.cuts, "cuts file")
    files.output(args.json, "JSON report")
    files.check()
    if out.suffix.lower() not in (".parquet", ".csv"):
        raise InputError(f"{out}: unknown output format {out.suffix!r} (use .parquet or .csv)")
    if args.no_velocity_filter and args.no_uniformity_filter:
        raise InputError("--no-velocity-filter and --no-uniformity-filter: nothing to do")
    cp = Path(args.cuts) if args.cuts else None
    jp = Path(args.json) if args.json and args.json != "-" else None
    for path, what in ((out, "output"), (cp, "cuts file"), (jp, "JSON report")):
        if path is None:
            continue
        if _same_file(path, src):
            raise InputError(f"{path}: the {what} would overwrite the input")
        if not path.parent.is_dir():
            raise InputError(f"{path}: the folder of the {what} does not exist")
    if cp is not None and cp.suffix.lower() not in (".csv", ".parquet"):
        raise InputError(f"{cp}: the cuts file must be .csv or .parquet")
    with files.locked():
        return _run(args, src, out, cp, jp)


def _run(args, src, out, cp, jp) -> int:
    from dapuzzo_nb.cli.outputs import emit_json
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.status import status_counts
    from dapuzzo_nb.tracking import table as T
    from dapuzzo_nb.tracking.filter_thresholds import suggestions_table
    from dapuzzo_nb.tracking.filters import UniformityFilterOptions, VelocityFilterOptions, filter_trajectories

    table = T.read_table(src)
    velocity = None
    if not args.no_velocity_filter:
        velocity = VelocityFilterOptions(args.min_frames, args.max_velocity, args.max_acceleration)
    elif args.max_velocity is not None or args.max_acceleration is not None:
        raise InputError("--max-velocity/--max-acceleration given with --no-velocity-filter")
    uniformity = None
    if not args.no_uniformity_filter:
        u = _uniformity(args.uniformity)
        if "min_density" in u:
            if u["min_density"] != int(u["min_density"]):
                raise InputError(f"--uniformity: min_density must be an integer, got {u['min_density']}")
            u["min_density"] = int(u["min_density"])
        extra = {}
        if args.uniformity_method == "neighbours":
            extra = {"drift_window": args.drift_window, "support": args.support, "velocity_model": args.velocity_model}
        elif (args.drift_window, args.support, args.velocity_model) != (8, 2, "median"):
            raise InputError("--drift-window, --support and --velocity-model belong to --uniformity-method neighbours")
        uniformity = UniformityFilterOptions(**u, **extra, method=args.uniformity_method)
    elif args.uniformity is not None:
        raise InputError("--uniformity given with --no-uniformity-filter")
    try:
        res = filter_trajectories(table, velocity, uniformity, name=str(src))
    except InputError as e:
        msg = str(e)
        raise InputError(msg if str(src) in msg else f"{src}: {msg}") from None
    filtered = res.filtered()
    meta = T.read_metadata(src)
    meta["filter"] = {"thresholds": res.thresholds, "input": str(src)}
    T.write_table(out, filtered, meta)
    if cp is not None:
        T.write_table(cp, res.cuts)
    summary = res.summary()
    report = {
        "input": str(src),
        "output": str(out),
        "thresholds": res.thresholds,
        "derived": res.suggestions,
        "summary": summary,
        "removed_by": status_counts(res.row_status[res.removed]) if res.removed.any() else {},
    }
    to_stdout = args.json == "-"
    log = sys.stderr if to_stdout else sys.stdout
    sug = suggestions_table(res)
    print("thresholds (given or derived from the data):", file=log)
    for _, r in sug.iterrows():
        used = r["used"]
        if used is None or (isinstance(used, float) and used != used):
            shown = "not used (the noise test decides)"
        else:
            shown = f"{used:.4g}" if isinstance(used, float) else str(used)
        stats = (
            ""
            if r["mean"] is None or r["mean"] != r["mean"]
            else (f"  (data: mean {r['mean']:.4g}, median {r['median']:.4g}, p99 {r['p99']:.4g}, max {r['max']:.4g})")
        )
        print(f"  {r['filter']:<10} {r['parameter']:<20} {shown}{stats}", file=log)
    print(
        f"rows {summary['rows_tracked']} tracked, {summary['rows_removed']} removed "
        f"({', '.join(f'{k} {v}' for k, v in report['removed_by'].items()) or 'none'}); trajectories "
        f"{summary['trajectories']} -> {summary['after_filtering']}, mean length {summary['length_frames']:.1f} -> "
        f"{summary['length_after_filtering_frames']:.1f} frames",
        file=log,
    )
    print(f"wrote {out}", file=log)
    if args.json:
        emit_json(args.json, report)
        if not to_stdout:
            print(f"wrote {jp}", file=log)
    return 0


def json_safe(o):
    """Plain JSON values (:func:`dapuzzo_nb.cli.outputs.json_safe`)."""
    from dapuzzo_nb.cli.outputs import json_safe as _json_safe

    return _json_safe(o)
