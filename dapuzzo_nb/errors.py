"""The one exception family the CLI turns into a clear message (no traceback)."""


class DapuzzoError(Exception):
    """Bad input or an impossible request; the message says what and where (file names included)."""


class InputError(DapuzzoError, ValueError):
    """Missing, corrupt or inconsistent input data."""
