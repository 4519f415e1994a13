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
        choices=["3nn", "mesh", "plane"],
        default="3nn",
        help="distance: plane through the 3 closest points (thesis), 2.5-D mesh, or k-neighbour plane",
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
    p.add_argument("--json", metavar="OUT", help="write the summary (and per-point distances) as JSON")
    p.add_argument("--report", metavar="OUT", help="write a self-contained HTML report")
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
    from pathlib import Path

    from dapuzzo_nb.compare.pipeline import compare_cloud_to_reference
    from dapuzzo_nb.compare.reference import read_reference
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.surface.io import read_point_cloud
    from dapuzzo_nb.viz.report import write_json, write_report

    cpath = Path(args.cloud)
    if not cpath.is_file():
        raise InputError(f"{cpath}: point-cloud file not found")
    try:
        cloud = read_point_cloud(cpath)
    except InputError as exc:
        msg = str(exc)
        raise InputError(msg if str(cpath) in msg else f"{cpath}: {msg}") from None
    ref, _profiles = read_reference(args.reference)
    T0 = _read_transform(args.initial_transform) if args.initial_transform else None
    try:
        res = compare_cloud_to_reference(
            cloud.xyz,
            ref,
            method=args.method,
            initial_transform=T0,
            align_reference=not args.no_align,
            reference_unit=args.reference_unit or "mm",
            check_units=args.reference_unit is None,
            curvature_radius_mm=args.curvature_radius,
        )
    except InputError as exc:
        raise InputError(f"{cpath.name} vs {Path(args.reference).name}: {exc}") from None
    print(
        f"reference points {res.n_reference} (used {res.n_used}, outside {res.n_outside}); "
        f"alignment RMS {res.alignment_rms_mm:.3f} mm, average error {res.alignment_mean_abs_mm:.3f} mm\n"
        f"signed distance mean {res.signed_mean_mm:.3f} std {res.signed_std_mm:.3f} "
        f"min {res.min_mm:.3f} max {res.max_mm:.3f} mm; absolute mean {res.abs_mean_mm:.3f} std {res.abs_std_mm:.3f} mm"
    )
    if args.json:
        write_json(args.json, res, per_point=True)
        print(f"wrote {args.json}")
    if args.report:
        write_report(args.report, res, title=f"{cpath.name} vs {Path(args.reference).name}", cloud_xyz=cloud.xyz)
        print(f"wrote {args.report}")
    return 0
