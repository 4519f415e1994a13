"""``dapuzzo track SESSION --out trajectories.parquet``: surface tracking through a sequence (thesis chapter 7).

Starts from the measured cloud of the first frame (``--cloud``, a ``dapuzzo measure`` PLY/CSV with image
coordinates, or measured here with the defaults of ``dapuzzo measure``), tracks every point with temporal and
spatial LSM, measures the surface again every ``--measure-every`` frames and imports new points where the
density fell, and writes the trajectory table (docs/tracking.md): one row per point and frame with X, Y, Z, their
covariance, u/v per camera, status, velocity and acceleration. Frames go to ``<out>.partial`` as they are done;
``--resume`` continues an interrupted run. A one-camera (or uncalibrated) session is tracked in 2-D.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    from dapuzzo_nb.tracking.options import MODES

    p = sub.add_parser("track", help="surface tracking through the sequence: temporal + spatial LSM (thesis ch. 7)")
    p.add_argument("session", help="session folder (docs/formats.md)")
    p.add_argument("--out", required=True, help="trajectory table (.parquet or .csv)")
    p.add_argument("--template", default=None, help="template camera (default: the cloud's, else the central one)")
    p.add_argument("--frames", default=None, metavar="A:B", help="first and last frame, inclusive (default: all)")
    p.add_argument("--preset", default="walking", help="table C.2 parameter set: walking, baseball (default walking)")
    p.add_argument("--step", type=int, default=None, metavar="PX", help="pixel shift of the surface measurements")
    p.add_argument("--cloud", default=None, help="measured cloud of the first frame (dapuzzo measure PLY/CSV)")
    p.add_argument(
        "--clouds",
        default=None,
        metavar="DIR",
        help="per-frame clouds of this session (dapuzzo measure --frames A:B --out DIR): the density refill reads "
        "a frame's cloud there when present instead of measuring it",
    )
    p.add_argument("--measure-every", type=int, default=None, metavar="N", help="surface measurement every N frames")
    p.add_argument("--mode", default=None, choices=MODES, help="temporal LSM against the reference or previous frame")
    p.add_argument(
        "--second-order-strain",
        default=None,
        metavar="S|off",
        help="reference mode: the temporal LSM uses the second-order shape function where the shape carried from "
        "the reference is strained beyond S (default 0.1); off: the affine one everywhere (the thesis)",
    )
    p.add_argument(
        "--frame-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="adds time_s and mm/s columns (default: the session's [metadata] frame_rate_hz, if any)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run of the same output")
    p.add_argument("--json", default=None, metavar="FILE", help="summary as JSON ('-': stdout, nothing else there)")
    p.add_argument(
        "--wallis",
        default="preset",
        metavar="on|off|KEY=VALUE,...",
        help="Wallis prefilter of every image (thesis 7.7.3): on, off, or its parameters (window, b, c, "
        "mean_fraction, std_fraction); default: the preset's (on for baseball, as the thesis)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.fileio import same_file, write_text_atomic
    from dapuzzo_nb.imaging.wallis import parse_wallis
    from dapuzzo_nb.pipeline.track import track_session
    from dapuzzo_nb.progress import progress

    wallis = "preset" if args.wallis == "preset" else parse_wallis(args.wallis)
    params = args.preset
    if args.second_order_strain is not None:
        from dapuzzo_nb.tracking.options import track_preset

        text = str(args.second_order_strain).strip().lower()
        try:
            strain = None if text == "off" else float(text)
        except ValueError:
            raise InputError(f"--second-order-strain {args.second_order_strain!r}: a number > 0 or off") from None
        params = track_preset(args.preset, second_order_strain=strain)
    out = Path(args.out)
    jp = None if args.json in (None, "-") else Path(args.json)
    if jp is not None and same_file(jp, out):
        raise InputError(f"--json {jp}: the same file as --out")
    if args.cloud and same_file(args.cloud, out):
        raise InputError(f"--out {out}: the same file as --cloud (inputs are never overwritten)")
    bar = progress(total=100, desc="tracking", disable=args.quiet)
    state = {"done": 0}

    def callback(fraction):
        pct = int(round(100 * fraction))
        if pct > state["done"]:
            bar.update(pct - state["done"])
            state["done"] = pct

    try:
        summary = track_session(
            args.session,
            out=out,
            template=args.template,
            frames=args.frames,
            params=params,
            cloud=args.cloud,
            measure_every=args.measure_every,
            mode=args.mode,
            step=args.step,
            frame_rate_hz=args.frame_rate,
            resume=args.resume,
            callback=callback,
            wallis=wallis,
            clouds=args.clouds,
        )
    finally:
        bar.close()
    d = summary.to_dict()
    for m in summary.messages:
        print(f"dapuzzo track: {m}", file=sys.stderr)
    text = (
        f"{summary.trajectories} trajectories over {summary.frames} frames ({summary.per_frame:.0f} per frame, mean "
        f"length {summary.mean_length:.1f} frames) written to {out}"
    )
    print(text, file=sys.stderr if args.json == "-" else sys.stdout)
    if args.json == "-":
        sys.stdout.write(json.dumps(d, indent=1) + "\n")
    elif jp is not None:
        write_text_atomic(jp, json.dumps(d, indent=1) + "\n")
    return 0
