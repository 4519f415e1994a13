"""``dapuzzo synth dummy-head OUT``: render a synthetic session of the dummy head (docs/synth.md)."""

from __future__ import annotations

import time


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
    d.add_argument("--frames", type=int, default=1, help="number of frames (motion + mouth opening) (default: 1)")
    d.set_defaults(func=run)
    p.set_defaults(func=_need_kind, synth_parser=p)


def _need_kind(args) -> int:
    from dapuzzo_nb.errors import InputError

    raise InputError("choose what to render, e.g. 'dapuzzo synth dummy-head OUT'")


def run(args) -> int:
    from dapuzzo_nb.synth.session import write_dummy_head_session

    t0 = time.perf_counter()
    out = write_dummy_head_session(
        args.out,
        rig=args.rig,
        seed=args.seed,
        projection=args.projection,
        scale=args.scale,
        frames=args.frames,
        progress=args.frames > 1,
    )
    print(f"wrote {out} ({args.rig}, {args.frames} frame(s), {time.perf_counter() - t0:.1f} s)")
    return 0
