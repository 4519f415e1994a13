"""``dapuzzo calibrate SESSION --target ...``: fully automatic calibration of a session (thesis 8.1.1, B.4).

Targets: ``field:FILE`` (coded reference field, reference_field.csv), ``charuco:COLSxROWS,SQUARE_MM,
MARKER_MM,DICTIONARY``, ``chessboard:COLSxROWS,SQUARE_MM`` (inner corners, as OpenCV counts them) or
``bar:LENGTH_MM`` (reference bar). Writes calibration.toml (camera names = image folders), optional
HTML report, OpenCV and OpenPTV files and a JSON summary (``--json -``: to stdout, and nothing else
there). Every file is written to a temporary name in its folder and renamed; no input is overwritten.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate the cameras of a session from a reference field, ChArUco board, chessboard or reference bar",
    )
    p.add_argument("session", help="session folder with images/<camera>/<frame:06d>.png")
    p.add_argument(
        "--target",
        required=True,
        help="field:FILE | charuco:COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY[,legacy] | chessboard:COLSxROWS,SQUARE_MM "
        "(inner corners, e.g. chessboard:9x6,25) | bar:LENGTH_MM",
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
    p.add_argument("--json", default=None, help="write a JSON summary here ('-': stdout, the text summary to stderr)")
    p.add_argument("--pixel-um", type=float, default=None, help="pixel size [µm] (default: from --initial, else 7.4)")
    p.add_argument(
        "--focal-mm",
        type=float,
        default=None,
        help="approximate camera constant [mm] (estimated from the targets when not given; required for bar:)",
    )
    p.add_argument("--initial", default=None, help="calibration.toml with approximate cameras")
    p.add_argument("--check", default="", help="comma-separated field point ids held out as check points")
    p.add_argument(
        "--detector", default=None, choices=("sb", "classic"), help="chessboard corner detector (default: classic)"
    )
    p.add_argument(
        "--blur-ratio",
        type=float,
        default=None,
        help="chessboard: leave out views whose edges are this many times wider than the camera's median (default 2; "
        "'inf' keeps all)",
    )
    p.add_argument(
        "--leave-one-out",
        action="store_true",
        help="moved targets: recalibrate without each pose in turn and print the spread of the baselines",
    )
    p.set_defaults(func=run)


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def _check_outputs(args, session: Path) -> None:
    images = session / "images"
    inputs = [Path(args.initial).resolve()] if args.initial else []
    for opt, value in (("--out", args.out), ("--report", args.report), ("--json", args.json)):
        if value in (None, "-"):
            continue
        p = Path(value)
        if _inside(p, images) or p.resolve() in inputs:
            raise InputError(f"{opt} {value}: refusing to overwrite an input of this run")
    for opt, value in (("--opencv", args.opencv), ("--openptv", args.openptv)):
        if value is not None and _inside(Path(value), images):
            raise InputError(f"{opt} {value}: refusing to write into the session's images/")


def _atomic(path: Path, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path`` and rename it to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _atomic_folder(folder: Path, write) -> list[Path]:
    """``write(tmp_folder)`` in a temporary folder beside ``folder``; each file is then renamed into it."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".dapuzzo-", dir=folder))
    try:
        write(tmp)
        out = []
        for f in sorted(tmp.iterdir()):
            os.replace(f, folder / f.name)
            out.append(folder / f.name)
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _summary_json(res, loo) -> dict:
    from dapuzzo_nb.camera import to_opencv

    def clean(v):
        return None if isinstance(v, float) and not np.isfinite(v) else v

    cams = []
    for cam in res.cameras:
        K = to_opencv(cam).K
        p = res.parameters[res.parameters.camera == cam.name]
        cams.append(
            {
                "name": cam.name,
                "size": list(cam.size),
                "fx_px": float(K[0, 0]),
                "fy_px": float(K[1, 1]),
                "parameters": {
                    r.parameter: {"value": float(r.value), "sigma": clean(float(r.sigma))} for r in p.itertuples()
                },
            }
        )
    stereo = [
        {k: (clean(v) if isinstance(v, float) else v) for k, v in r.items()} for r in res.stereo.to_dict("records")
    ]
    out = {
        "target": res.target,
        "sigma0_px": float(res.sigma0_px),
        "sigma0_um": float(res.sigma0_um),
        "redundancy": int(res.redundancy),
        "converged": bool(res.converged),
        "observations": int(len(res.residuals)),
        "observations_used": int(res.residuals["used"].sum()),
        "cameras": cams,
        "stereo": stereo,
        "skipped": [{"camera": s.camera, "frame": int(s.frame), "reason": s.reason} for s in res.skipped.itertuples()],
        "notes": list(res.notes),
    }
    if loo is not None:
        out["leave_one_pose_out"] = [
            {k: (clean(v) if isinstance(v, float) else v) for k, v in r.items()} for r in loo.to_dict("records")
        ]
    return out


def run(args) -> int:
    from dapuzzo_nb.cli.outputs import RunFiles

    session = Path(args.session)
    if not session.is_dir():
        raise InputError(f"session folder not found: {session}")
    _check_outputs(args, session)
    out = Path(args.out) if args.out else session / "calibration.toml"
    files = RunFiles("calibrate")
    files.inputs_under(session / "images", "image")
    files.input(args.initial, "initial calibration")
    files.output(out, "calibration")
    files.output(args.report, "report")
    files.output(args.json, "JSON summary")
    files.check()
    with files.locked():
        return _calibrate(args, session, out)


def _calibrate(args, session: Path, out: Path) -> int:
    from dapuzzo_nb.calibration.chessboard import ChessboardOptions
    from dapuzzo_nb.calibration.export import write_opencv, write_openptv_all, write_report, write_result_toml
    from dapuzzo_nb.calibration.session import calibrate_session
    from dapuzzo_nb.calibration.validate import leave_one_pose_out
    from dapuzzo_nb.camera import read_calibration

    free = (
        () if args.free.strip().lower() in ("", "none") else tuple(s.strip() for s in args.free.split(",") if s.strip())
    )
    initial = read_calibration(args.initial) if args.initial else None
    try:
        check = tuple(int(s) for s in args.check.split(",") if s.strip())
    except ValueError:
        raise InputError(f"--check {args.check!r}: expected comma-separated integer point ids") from None
    opts = {}
    if args.detector is not None:
        opts["detector"] = args.detector
    if args.blur_ratio is not None:
        opts["blur_ratio"] = args.blur_ratio
    res = calibrate_session(
        session,
        args.target,
        free=free,
        pixel_um=args.pixel_um,
        focal_mm=args.focal_mm,
        initial=initial,
        check_ids=check,
        chessboard=ChessboardOptions(**opts),
    )
    loo = leave_one_pose_out(res)[1] if args.leave_one_out else None
    text = sys.stderr if args.json == "-" else sys.stdout
    _atomic(out, lambda p: write_result_toml(res, p))
    print(res.summary(), file=text)
    print(f"written: {out}", file=text)
    if loo is not None:
        for r in loo.itertuples():
            print(
                f"leave-one-pose-out {r.camera_a}-{r.camera_b}: baseline spread σ {r.jackknife_sigma_mm:.4f} mm over "
                f"{r.n_poses} poses, {r.ratio:.2f} x the σ from the covariance ({r.baseline_sigma_mm:.4f} mm)",
                file=text,
            )
    if args.report:
        print(f"report: {_atomic(Path(args.report), lambda p: write_report(res, p))}", file=text)
    if args.opencv:
        _atomic_folder(Path(args.opencv), lambda d: write_opencv(res, d))
        print(f"OpenCV files: {args.opencv}", file=text)
    if args.openptv:
        written = []
        _atomic_folder(Path(args.openptv), lambda d: written.append(write_openptv_all(res, d)))
        files, msg = written[0]
        print(f"OpenPTV files: {args.openptv}" if files else msg, file=text)
    if args.json:
        doc = json.dumps(_summary_json(res, loo), indent=1) + "\n"
        if args.json == "-":
            sys.stdout.write(doc)
        else:
            _atomic(Path(args.json), lambda p: p.write_text(doc, encoding="utf-8"))
    for r in res.skipped.itertuples():
        print(f"skipped {r.camera} frame {r.frame}: {r.reason}", file=text)
    return 0
