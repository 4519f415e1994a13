"""``dapuzzo calibrate SESSION --target ...``: fully automatic calibration of a session (thesis 8.1.1, B.4).

Targets: ``field:FILE`` (coded reference field, reference_field.csv), ``charuco:COLSxROWS,SQUARE_MM,
MARKER_MM,DICTIONARY`` or ``bar:LENGTH_MM`` (reference bar). Writes calibration.toml (camera names =
image folders), optional HTML report, OpenCV and OpenPTV files.
"""

from __future__ import annotations

from pathlib import Path

from dapuzzo_nb.errors import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate the cameras of a session from a reference field, ChArUco board or reference bar"
    )
    p.add_argument("session", help="session folder with images/<camera>/<frame:06d>.png")
    p.add_argument(
        "--target",
        required=True,
        help="field:FILE | charuco:COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY[,legacy] | bar:LENGTH_MM",
    )
    p.add_argument(
        "--free",
        default="c,xh,yh,k1,k2,p1,p2,sc,sh",
        help="interior parameters to estimate (of c,xh,yh,k1,k2,k3,p1,p2,sc,sh; 'none' for none)",
    )
    p.add_argument("--out", default=None, help="output calibration.toml (default SESSION/calibration.toml)")
    p.add_argument("--report", default=None, help="write an HTML report here")
    p.add_argument("--opencv", default=None, help="folder for OpenCV yml/npz files")
    p.add_argument("--openptv", default=None, help="folder for OpenPTV .ori/.addpar files")
    p.add_argument("--pixel-um", type=float, default=None, help="pixel size [µm] (default: from --initial, else 7.4)")
    p.add_argument(
        "--focal-mm",
        type=float,
        default=None,
        help="approximate camera constant [mm] (estimated from the targets when not given; required for bar:)",
    )
    p.add_argument("--initial", default=None, help="calibration.toml with approximate cameras")
    p.add_argument("--check", default="", help="comma-separated field point ids held out as check points")
    p.set_defaults(func=run)


def run(args) -> int:
    from dapuzzo_nb.calibration.export import write_opencv, write_openptv_all, write_report, write_result_toml
    from dapuzzo_nb.calibration.session import calibrate_session
    from dapuzzo_nb.camera import read_calibration

    session = Path(args.session)
    if not session.is_dir():
        raise InputError(f"session folder not found: {session}")
    free = (
        () if args.free.strip().lower() in ("", "none") else tuple(s.strip() for s in args.free.split(",") if s.strip())
    )
    initial = read_calibration(args.initial) if args.initial else None
    try:
        check = tuple(int(s) for s in args.check.split(",") if s.strip())
    except ValueError:
        raise InputError(f"--check {args.check!r}: expected comma-separated integer point ids") from None
    res = calibrate_session(
        session,
        args.target,
        free=free,
        pixel_um=args.pixel_um,
        focal_mm=args.focal_mm,
        initial=initial,
        check_ids=check,
    )
    out = Path(args.out) if args.out else session / "calibration.toml"
    write_result_toml(res, out)
    print(res.summary())
    print(f"written: {out}")
    if args.report:
        print(f"report: {write_report(res, args.report)}")
    if args.opencv:
        write_opencv(res, args.opencv)
        print(f"OpenCV files: {args.opencv}")
    if args.openptv:
        _, msg = write_openptv_all(res, args.openptv)
        print(msg)
    for r in res.skipped.itertuples():
        print(f"skipped {r.camera} frame {r.frame}: {r.reason}")
    return 0
