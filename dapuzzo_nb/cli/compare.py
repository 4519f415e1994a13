"""``dapuzzo compare CLOUD REFERENCE``: align a CMM reference to a measured cloud and report the
point-to-surface distances (thesis §6.3–6.4); JSON and a self-contained HTML report."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="compare a measured point cloud with a CMM reference (ICP + distances, thesis ch. 6)",
        description="Align REFERENCE (CMM points or profiles) to CLOUD with robust point-to-plane ICP, then "
        "compute each reference point's signed distance to the cloud (thesis section 6.3).",
    )
    p.add_argument("cloud", help="measured point cloud, PLY or CSV [mm]")
    p.add_argument("reference", help="reference points: CSV (x,y,z or x_mm,y_mm,z_mm [,profile]) or PLY")
    p.add_argument(
        "--method",
        choices=["3nn", "3nn-robust", "mesh", "plane", "quadric"],
        default="3nn",
        help="distance: plane through the 3 closest points (exactly the thesis, the default); 3nn-robust (a variant "
        "that skips badly shaped or tilted triangles and reports smaller distances on noisy clouds, docs/compare.md); "
        "2.5-D mesh; k-neighbour least-squares plane or quadric",
    )
    p.add_argument(
        "--reference-unit",
        choices=["mm", "cm", "m", "in", "um"],
        default=None,
        help="unit of the reference coordinates; without it mm is assumed and a reference whose extent "
        "differs from the cloud's by more than 7x is refused",
    )
    p.add_argument(
        "--initial-transform",
        metavar="JSON",
        help="JSON file with a 4x4 matrix (reference -> cloud) as start, or a dict with key 'transform'",
    )
    p.add_argument("--no-align", action="store_true", help="use the initial transform (or identity) as is")
    p.add_argument(
        "--curvature-radius",
        type=float,
        default=5.0,
        metavar="MM",
        help="smallest curvature radius for the facet error (default 5 mm, as the thesis)",
    )
    p.add_argument("--max-iterations", type=int, default=100, metavar="N", help="ICP iterations at most (default 100)")
    p.add_argument(
        "--keep-failed-alignment",
        action="store_true",
        help="keep (write, exit 0, with a warning) a result whose alignment failed a check: ICP not converged, "
        "reference not fitting the cloud (mirrored, another object); without it such a run is an error (exit 3)",
    )
    p.add_argument(
        "--json", metavar="OUT", help="write the summary and per-point distances as JSON ('-': stdout, nothing else)"
    )
    p.add_argument("--report", metavar="OUT", help="write a self-contained HTML report")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _read_transform(path):
    from pathlib import Path

    from dapuzzo_nb.errors import InputError

    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: initial transform file not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read the initial transform as JSON ({exc})") from None
    if isinstance(data, dict):
        data = data.get("transform")
    from dapuzzo_nb.compare.icp import check_transform

    try:
        return check_transform(data, f"{p}")
    except InputError as exc:
        raise InputError(str(exc)) from None


def run(args) -> int:
    import sys

    from dapuzzo_nb.cli.outputs import RunFiles, emit_json, log_stream
    from dapuzzo_nb.compare.pipeline import compare_cloud_to_reference
    from dapuzzo_nb.compare.reference import read_reference
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.progress import StageProgress
    from dapuzzo_nb.surface.io import read_point_cloud
    from dapuzzo_nb.viz.report import write_report

    log = log_stream(args.json)
    if args.max_iterations < 1:
        raise InputError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    files = RunFiles("compare")
    cpath = files.input(args.cloud, "point cloud")
    rpath = files.input(args.reference, "reference")
    files.input(args.initial_transform, "initial transform")
    files.output(args.json, "JSON summary")
    files.output(args.report, "HTML report")
    files.check()
    if not cpath.is_file():
        raise InputError(f"{cpath}: point-cloud file not found")
    align = not args.no_align
    weights = {"reading": 1, "normals": 1}
    weights.update({"coarse start": 2, "icp": 4, "reflection check": 6} if align else {})
    weights.update({"distances": 1, "writing": 2 if args.report else 0.2})
    with files.locked():
        bar = StageProgress(weights, desc="compare", disable=args.quiet)
        try:
            bar.stage("reading")
            try:
                cloud = read_point_cloud(cpath)
            except InputError as exc:
                msg = str(exc)
                raise InputError(msg if str(cpath) in msg else f"{cpath}: {msg}") from None
            ref, _profiles = read_reference(rpath)
            T0 = _read_transform(args.initial_transform) if args.initial_transform else None
            try:
                res = compare_cloud_to_reference(
                    cloud.xyz,
                    ref,
                    method=args.method,
                    initial_transform=T0,
                    align_reference=align,
                    reference_unit=args.reference_unit or "mm",
                    check_units=args.reference_unit is None,
                    curvature_radius_mm=args.curvature_radius,
                    icp_options={"max_iterations": int(args.max_iterations)},
                    callback=bar.stage,
                )
            except InputError as exc:
                raise InputError(f"{cpath.name} vs {rpath.name}: {exc}") from None
            if res.problems and not args.keep_failed_alignment:
                res.raise_problems(f"{cpath.name} vs {rpath.name}")
            bar.stage("writing")
            if args.json:
                emit_json(args.json, res.to_dict(per_point=True))
            if args.report:
                write_report(args.report, res, title=f"{cpath.name} vs {rpath.name}", cloud_xyz=cloud.xyz)
        except BaseException:
            bar.close(complete=False)
            raise
        bar.close()
    for problem in res.problems:
        print(f"dapuzzo compare: warning (kept with --keep-failed-alignment): {problem}", file=sys.stderr)
    print(
        f"method {res.method}; reference points {res.n_reference} (used {res.n_used}, outside {res.n_outside}); "
        f"alignment RMS {res.alignment_rms_mm:.3f} mm, average error {res.alignment_mean_abs_mm:.3f} mm"
        f"{'' if res.alignment_converged or not align else ' (NOT converged)'}\n"
        f"signed distance mean {res.signed_mean_mm:.3f} std {res.signed_std_mm:.3f} "
        f"min {res.min_mm:.3f} max {res.max_mm:.3f} mm; "
        f"absolute mean {res.abs_mean_mm:.3f} std {res.abs_std_mm:.3f} mm",
        file=log,
    )
    for out in (args.json, args.report):
        if out and out != "-":
            print(f"wrote {out}", file=log)
    return 0
