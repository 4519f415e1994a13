"""The files of one command-line run: inputs are never overwritten, outputs are checked, locked and
written atomically (shared by the subcommands; not a subcommand itself).

:class:`RunFiles` collects the run's inputs and outputs; :meth:`RunFiles.check` refuses an output that is an
input of the run or another output of the same run (before any work is done); :meth:`RunFiles.locked`
holds an :class:`~dapuzzo_nb.fileio.OutputLock` on every output while the run writes, so a second run on the
same output is refused. Every writer behind the subcommands writes to a temporary file in the output's folder
and renames it when complete (:func:`dapuzzo_nb.fileio.atomic_write`). ``--json -`` means stdout:
:func:`emit_json` writes the JSON there and nothing else; :func:`log_stream` sends every other message to
stderr in that case.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import OutputLock, same_file, write_text_atomic

STDOUT = "-"


class RunFiles:
    """Inputs and outputs of one run (see the module docstring)."""

    def __init__(self, command: str):
        self.command = command
        self.inputs: list[tuple[Path, str]] = []
        self.outputs: list[tuple[Path, str]] = []

    def input(self, path, what: str) -> Path | None:
        """Register an input file (None is ignored)."""
        if path is None:
            return None
        p = Path(path)
        self.inputs.append((p, what))
        return p

    def inputs_under(self, folder, what: str) -> None:
        """Register every file under ``folder`` (if it exists) as an input."""
        folder = Path(folder)
        if folder.is_dir():
            for p in sorted(folder.rglob("*")):
                if p.is_file():
                    self.inputs.append((p, f"{what} file"))

    def output(self, path, what: str) -> Path | None:
        """Register an output file (None and ``-``, stdout, are not files)."""
        if path is None or str(path) == STDOUT:
            return None
        p = Path(path)
        self.outputs.append((p, what))
        return p

    def check(self) -> None:
        """Refuse (InputError) an output that is an input, another output, a folder, or in a missing folder that
        cannot be made because a file is in the way."""
        for i, (p, what) in enumerate(self.outputs):
            if p.is_dir():
                raise InputError(f"{p}: the {what} is a folder; give a file name")
            for q, qwhat in self.inputs:
                if same_file(p, q):
                    raise InputError(f"{p}: the {what} would overwrite the input {qwhat} of this run")
            for q, qwhat in self.outputs[:i]:
                if same_file(p, q):
                    raise InputError(f"{p}: the {what} and the {qwhat} are the same file; give two names")
            parent = p.parent
            while not parent.exists() and parent != parent.parent:
                parent = parent.parent
            if parent.exists() and not parent.is_dir():
                raise InputError(f"{p}: cannot write the {what}: {parent} is a file, not a folder")

    @contextlib.contextmanager
    def locked(self):
        """Hold a lock file on every output while the block runs (a second run on one of them is refused)."""
        with contextlib.ExitStack() as stack:
            for p, _ in self.outputs:
                stack.enter_context(OutputLock(p))
            yield self


def log_stream(*json_args):
    """Where messages go: stderr when any of ``json_args`` is ``-`` (stdout holds the JSON), else stdout."""
    return sys.stderr if any(a is not None and str(a) == STDOUT for a in json_args) else sys.stdout


def json_safe(o):
    """Plain JSON values: numpy scalars and arrays converted, NaN and infinities as null, Paths as strings."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return [json_safe(v) for v in o.tolist()]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (str, int, float, bool)):
        return o
    return str(o)


def emit_json(target, data, *, indent: int = 1) -> Path | None:
    """Write ``data`` as JSON to ``target``: ``-`` is stdout (the JSON and nothing else), else a file written
    atomically. Returns the file's path (None for stdout)."""
    text = json.dumps(json_safe(data), indent=indent, allow_nan=False) + "\n"
    if str(target) == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
        return None
    return write_text_atomic(target, text)


__all__ = ["RunFiles", "STDOUT", "emit_json", "json_safe", "log_stream"]
