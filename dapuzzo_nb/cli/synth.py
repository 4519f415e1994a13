"""``dapuzzo synth dummy-head OUT`` / ``dapuzzo synth body OUT``: render synthetic sessions (docs/synth.md).

The session is rendered into a temporary folder beside OUT and renamed to OUT when complete, so an
interrupted or failed run (a full disk) leaves no half session; a lock file refuses a second run on OUT.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("synth", help="synthetic lab: render sessions with exact ground truth")
    kinds = p.add_subparsers(dest="synth_kind", metavar="KIND")
    d = kinds.add_parser("dummy-head", help="the dummy head of thesis 6.1 seen by a thesis rig")
    from dapuzzo_nb.synth.rigs import RIG_NAMES

    d.add_argument("out", help="output session folder (created; must not hold a session yet)")
    d.add_argument("--rig", default="validation-triplet", choices=RIG_NAMES, help="camera rig (default: %(default)s)")
    d.add_argument("--seed", type=int, default=0, help="slide pattern, texture, noise and CMM seed (default: 0)")
    d.add_argument(
        "--projection",
        dest="projection",
        action="store_true",
        default=True,
        help="random pattern from a slide projector (default)",
    )
    d.add_argument(
        "--no-projection", dest="projection", action="store_false", help="room light and the weak skin texture only"
    )
    d.add_argument("--scale", type=float, default=1.0, help="image size factor, e.g. 0.5 for 320x240 (default: 1)")
    d.add_argument("--frames", type=int, default=1, help="number of frames (default: 1)")
    from dapuzzo_nb.synth.head_motion import MOTIONS

    d.add_argument("--motion", default="nod", choices=MOTIONS, help="head motion of a sequence (default: %(default)s)")
    d.add_argument(
        "--skin",
        default="weak",
        choices=("weak", "tracking"),
        help="skin texture glued to the head: 'weak' (the default look) or 'tracking' (strong enough to track "
        "without projection, synth.render.tracking_skin)",
    )
    d.set_defaults(func=run)
    _register_body(kinds, RIG_NAMES)
    p.set_defaults(func=_need_kind, synth_parser=p)


def _register_body(kinds, rig_names) -> None:
    from dapuzzo_nb.synth.body_motion import MOTION_NAMES

    b = kinds.add_parser("body", help="a moving human body (thesis 7.7: walking pair, baseball triplet)")
    b.add_argument("out", help="output session folder (created; must not hold a session yet)")
    b.add_argument("--motion", default="walking", choices=MOTION_NAMES, help="motion (default: %(default)s)")
    b.add_argument(
        "--rig",
        default=None,
        choices=rig_names,
        help="camera rig (default: walking-pair for walking, baseball-triplet for pitch)",
    )
    b.add_argument("--frames", type=int, default=None, help="number of frames (default: 55 walking, 71 pitch)")
    b.add_argument("--scale", type=float, default=1.0, help="image size factor, e.g. 0.25 for tests (default: 1)")
    b.add_argument("--seed", type=int, default=0, help="texture, noise and truth-point seed (default: 0)")
    b.add_argument(
        "--truth-points",
        type=int,
        default=5000,
        help="material points followed in truth/tracks.parquet (default: %(default)s)",
    )
    b.add_argument("--supersampling", type=int, default=2, help="rays per pixel per axis, 1..8 (default: 2)")
    b.set_defaults(func=run_body)


def _need_kind(args) -> int:
    from dapuzzo_nb.errors import InputError

    raise InputError("choose what to render, e.g. 'dapuzzo synth dummy-head OUT'")


@contextlib.contextmanager
def _whole_folder(out):
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block completes (remove it when it
    fails). ``out`` must not exist or be an empty folder."""
    from dapuzzo_nb.errors import InputError
    from dapuzzo_nb.fileio import OutputLock

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        what = "already holds a session (images/)" if (out / "images").exists() else "is not empty"
        raise InputError(f"{out}: the folder {what}; choose a new or an empty folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
        if tmp.exists():
            shutil.rmtree(tmp)
        try:
            yield tmp
            if out.is_dir():
                out.rmdir()  # empty (checked above)
            os.rename(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def run(args) -> int:
    from dapuzzo_nb.synth.render import RenderSettings, tracking_skin
    from dapuzzo_nb.synth.session import write_dummy_head_session

    t0 = time.perf_counter()
    with _whole_folder(args.out) as tmp:
        write_dummy_head_session(
            tmp,
            settings=tracking_skin(args.scale) if args.skin == "tracking" else RenderSettings(),
            motion=args.motion,
            rig=args.rig,
            seed=args.seed,
            projection=args.projection,
            scale=args.scale,
            frames=args.frames,
            progress=args.frames > 1,
        )
    print(f"wrote {args.out} ({args.rig}, {args.frames} frame(s), {time.perf_counter() - t0:.1f} s)")
    return 0


def run_body(args) -> int:
    from dapuzzo_nb.synth.body_render import BodyRenderSettings
    from dapuzzo_nb.synth.body_session import write_body_session

    t0 = time.perf_counter()
    with _whole_folder(args.out) as tmp:
        write_body_session(
            tmp,
            args.motion,
            rig=args.rig,
            frames=args.frames,
            scale=args.scale,
            seed=args.seed,
            settings=BodyRenderSettings(supersampling=args.supersampling),
            truth_points=args.truth_points,
            progress=args.frames is None or args.frames > 1,
        )
    out = Path(args.out)
    meta = __import__("json").loads((out / "truth" / "settings.json").read_text())
    print(f"wrote {out} ({meta['motion']}, {meta['rig']}, {meta['frames']} frame(s), {time.perf_counter() - t0:.1f} s)")
    return 0
