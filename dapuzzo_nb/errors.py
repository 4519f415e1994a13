"""The exception family the CLI turns into a clear message (no traceback), and its exit codes.

- :class:`InputError` (exit 2): missing, corrupt or inconsistent input; the message names the file and field.
- :class:`ResultError` (exit 3): the run went through but its result fails a check that makes it
  untrustworthy (an alignment that did not converge, a reference that does not fit the cloud, no 3-D
  points); the message says which check and how to override it where that is possible.

Anything else raised inside the library is a bug: ``dapuzzo`` prints its traceback and exits with
:data:`EXIT_BUG`, never dressed as a user error.
"""

EXIT_OK = 0
#: bad input, a file problem (not found, permission, disk full) or an output refused (lock, input overwritten)
EXIT_INPUT = 2
#: the run finished but its result failed a check (see :class:`ResultError`)
EXIT_RESULT = 3
#: an internal error (a bug): the traceback is printed
EXIT_BUG = 70
#: interrupted (Ctrl-C); results written so far are kept
EXIT_INTERRUPTED = 130


class DapuzzoError(Exception):
    """Bad input or an impossible request; the message says what and where (file names included)."""

    exit_code = EXIT_INPUT


class InputError(DapuzzoError, ValueError):
    """Missing, corrupt or inconsistent input data."""


class ResultError(DapuzzoError):
    """The computation finished, but its result failed a check and must not be trusted (see the module docstring)."""

    exit_code = EXIT_RESULT
