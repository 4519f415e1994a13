"""``dapuzzo import SESSION SOURCE...``: a session folder from video files or image files (thesis 7.7.1, 8.1.1).

Each SOURCE is one camera: a video file (every decodable frame, with its timestamp), an image folder,
or a quoted glob pattern (``'calib/left*.jpg'``; the frame number is the last run of digits of each
file name, the same frames in every camera)::

    dapuzzo import stereo 'calib/left*.jpg' 'calib/right*.jpg' --names left,right
    dapuzzo import walk left.avi right.avi --fields odd
    dapuzzo import clap cam1.mp4 cam2.mp4 cam3.mp4 --sync audio

``--sync audio|brightness|motion|image|auto`` estimates the time offsets of unsynchronised camcorders
(docs/acquisition.md) and resamples every camera to the first video's frame instants.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("import", help="make a session from video files or image files (one source per camera)")
    p.add_argument("session", help="session folder to create or extend (new camera folders only)")
    p.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="video file, image folder or quoted glob pattern ('calib/left*.jpg'), one per camera",
    )
    p.add_argument("--names", default=None, help="camera names, comma separated (default: from the sources)")
    p.add_argument(
        "--fields",
        choices=("odd", "even", "both"),
        default=None,
        help="interlaced video: keep the odd or even field of every frame, or both as consecutive frames",
    )
    p.add_argument(
        "--field-order",
        choices=("tff", "bff"),
        default="tff",
        help="--fields both: which field was exposed first (tff: even rows 0, 2, …; default tff)",
    )
    p.add_argument("--colour", action="store_true", help="keep colour (default: grey)")
    p.add_argument(
        "--sync",
        choices=("audio", "brightness", "motion", "image", "auto"),
        default=None,
        help="synchronise unsynchronised videos by a clap (audio) or the image content",
    )
    p.add_argument(
        "--resample",
        choices=("nearest", "linear"),
        default="nearest",
        help="--sync: nearest frame (residual offsets reported) or linear blend of the two nearest",
    )
    p.add_argument("--json", default=None, help="write a summary as JSON ('-' for stdout)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from dapuzzo_nb.acquisition.importing import import_sources
    from dapuzzo_nb.errors import InputError

    names = None
    if args.names is not None:
        names = [n for n in args.names.split(",")]
        if any(not n.strip() for n in names):
            raise InputError(f"--names {args.names!r}: empty camera name")
    if args.json and args.json != "-":
        out = Path(args.json).resolve()
        if any(Path(s).resolve() == out for s in args.sources):
            raise InputError(f"--json {args.json}: is an input of this run")
    summary = import_sources(
        args.session,
        args.sources,
        names,
        fields=args.fields,
        field_order=args.field_order,
        grey=not args.colour,
        sync=args.sync,
        resample=args.resample,
        show_progress=not args.quiet,
    )
    doc = summary.to_json()
    talk = sys.stderr if args.json == "-" else sys.stdout
    print(
        f"{summary.session}: {len(summary.frames)} frames of {', '.join(summary.cameras)} ({summary.kind})", file=talk
    )
    for m in summary.messages:
        print(f"  {m}", file=talk)
    if args.json == "-":
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
    elif args.json:
        import os

        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    return 0
