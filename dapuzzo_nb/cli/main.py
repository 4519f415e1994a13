"""The single command-line entry point ``dapuzzo`` with one subcommand per pipeline step.

Each subcommand lives in ``dapuzzo_nb/cli/<name>.py`` and defines ``register(subparsers)`` (adds its
parser and sets ``func``). Exit codes (:mod:`dapuzzo_nb.errors`):

- 0: a result the user can trust was written;
- 2: bad input, a file problem (not found, permission, disk full) or a refused output (it would overwrite an
  input, another run holds its lock): one line on stderr, no traceback;
- 3: the run went through but its result failed a check (:class:`~dapuzzo_nb.errors.ResultError`, e.g. an
  alignment that did not converge): one line on stderr;
- 70: an internal error, a bug: the traceback is printed, with a line asking to report it;
- 130: interrupted; results written so far are kept.

The ``dapuzzo`` console script is :func:`entry`: it runs :func:`main`, flushes stdout and stderr and ends the
process with ``os._exit``, skipping the interpreter's teardown (0.35–0.55 s after a measurement of an 800 × 600
triplet: freeing the modules, numba's and LLVM's finalizers). Every output is complete and renamed, and every
lock released, before :func:`main` returns. ``DAPUZZO_CLEAN_EXIT=1`` keeps the normal teardown (for tools that
need it, such as coverage).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

# numpy asks the kernel for transparent huge pages for every large array (madvise). Where the kernel then compacts
# memory on the first fault (THP defrag "madvise", the default of many Linux distributions), the first large arrays
# of a fresh process stall: 1.2-2.2 s of a 6-8 s `dapuzzo measure` of an 800 x 600 triplet (docs/performance.md).
# The command-line process owns its numpy, so it turns that off before numpy is imported, unless the user set it.
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

# pipeline order; a module that is not there yet is skipped
SUBCOMMANDS = (
    "import_",
    "synth",
    "calibrate",
    "lsm",
    "measure",
    "compare",
    "track",
    "filter",
    "keypoints",
    "info",
    "daemon",
)


def _command_name(module: str) -> str:
    return module.rstrip("_")  # import_ -> import


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or with ``only`` (a subcommand name) of that one alone: a run imports the
    modules of its own step, not those of every step (seconds of imports per process)."""
    parser = argparse.ArgumentParser(
        prog="dapuzzo",
        description="Surface measurement and tracking of human body parts from multi-station images (D'Apuzzo 2003).",
    )
    from dapuzzo_nb import __version__

    parser.add_argument("--version", action="version", version=f"dapuzzo_nb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        if only is not None and _command_name(name) != only:
            continue
        try:
            mod = importlib.import_module(f"dapuzzo_nb.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"dapuzzo_nb.cli.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def _file_problem(exc: OSError) -> str:
    """One line for an operating-system error on a file (names the file when the error carries it)."""
    what = exc.strerror or str(exc)
    if exc.filename is not None:
        name = exc.filename.decode(errors="replace") if isinstance(exc.filename, bytes) else str(exc.filename)
        return f"{name}: {what}"
    return what


def _requested(argv) -> str | None:
    """The subcommand a command line names (its first word that is not an option), when it is a known one."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in {_command_name(n) for n in SUBCOMMANDS} else None


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=_requested(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from dapuzzo_nb.errors import EXIT_BUG, EXIT_INPUT, EXIT_INTERRUPTED, DapuzzoError

    _one_line_warnings(args.command)
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("dapuzzo: interrupted; results written so far are kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    except DapuzzoError as exc:
        print(f"dapuzzo {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return int(getattr(exc, "exit_code", EXIT_INPUT))
    except OSError as exc:  # a file problem: missing, permission, disk full, ...
        print(f"dapuzzo {args.command}: error: {_one_line(_file_problem(exc))}", file=sys.stderr)
        return EXIT_INPUT
    except Exception:  # a bug: show it as one
        traceback.print_exc(file=sys.stderr)
        print(
            f"dapuzzo {args.command}: internal error (a bug in dapuzzo_nb, not a problem of your input); please "
            "report it with the traceback above",
            file=sys.stderr,
        )
        return EXIT_BUG
    return int(rc or 0)


def entry() -> None:
    """The ``dapuzzo`` console script (see the module docstring): the command runs in the resident process when
    one serves it (``dapuzzo daemon start``, :mod:`dapuzzo_nb.cli.resident`), else here."""
    argv = sys.argv[1:]
    command = _requested(argv)
    rc = None
    if command is not None:
        from dapuzzo_nb.cli import resident_client  # the standard library only; DAPUZZO_DAEMON is read there

        if command not in resident_client.LOCAL_COMMANDS:
            rc = resident_client.forward(argv)
    if rc is None:
        rc = main(argv)
    if os.environ.get("DAPUZZO_CLEAN_EXIT", "") not in ("", "0"):
        sys.exit(rc)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    os._exit(rc)


def _one_line_warnings(command: str) -> None:
    """The package's warnings (e.g. ``MatchingWarning``: a step discarded much of its input) as one line each,
    ``dapuzzo COMMAND: warning: ...``, instead of Python's file, line and source text; other warnings as Python
    shows them. A message repeated word for word is shown once."""
    import warnings

    shown: set[str] = set()
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not (category.__module__.startswith("dapuzzo_nb") or str(filename).startswith(_PACKAGE_DIR)):
            return default(message, category, filename, lineno, file, line)
        text = _one_line(message)
        if text not in shown:
            shown.add(text)
            print(f"dapuzzo {command}: warning: {text}", file=file or sys.stderr)

    warnings.showwarning = show


_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _one_line(msg) -> str:
    return " ".join(str(msg).split())


if __name__ == "__main__":
    entry()
