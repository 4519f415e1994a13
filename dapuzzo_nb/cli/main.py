"""The single command-line entry point ``dapuzzo`` with one subcommand per pipeline step.

Each subcommand lives in ``dapuzzo_nb/cli/<name>.py`` and defines ``register(subparsers)`` (adds its
parser and sets ``func``). Errors of the :class:`~dapuzzo_nb.errors.DapuzzoError` family, bad files
and bad values end in one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# pipeline order; a module that is not there yet is skipped
SUBCOMMANDS = ("import_", "synth", "calibrate", "lsm", "measure", "compare", "track", "filter", "keypoints", "info")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dapuzzo",
        description="Surface measurement and tracking of human body parts from multi-station images (D'Apuzzo 2003).",
    )
    from dapuzzo_nb import __version__

    parser.add_argument("--version", action="version", version=f"dapuzzo_nb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"dapuzzo_nb.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"dapuzzo_nb.cli.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from dapuzzo_nb.errors import DapuzzoError

    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("dapuzzo: interrupted; results written so far are kept", file=sys.stderr)
        return 130
    except (DapuzzoError, ValueError, OSError) as exc:
        print(f"dapuzzo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
