"""``dapuzzo info SESSION``: list cameras, frames and calibration of a session folder."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("info", help="describe a session folder (cameras, frames, calibration)")
    p.add_argument("session", help="session folder")
    p.set_defaults(func=run)


def run(args) -> int:
    from dapuzzo_nb.acquisition.session import Session

    s = Session.open(args.session)
    print(s.describe())
    return 0
