"""The client side of the resident process (:mod:`dapuzzo_nb.cli.resident`): find its socket, hand it a command, relay
signals, return the exit code. Imported by every ``dapuzzo`` command before anything else, so only the standard
library at module level."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sys
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent.parent
#: commands that are never handed to a resident process
LOCAL_COMMANDS = frozenset({"daemon"})
#: environment read once at a process's start (by numba, numpy, the BLAS): a resident process serves only commands
#: whose environment has the same values
_IMPORT_TIME_PREFIXES = ("NUMBA_",)
_IMPORT_TIME_KEYS = (
    "PYTHONPATH",
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMPY_MADVISE_HUGEPAGE",
)
SET_BY_RESIDENT = {"NUMBA_THREADING_LAYER": "workqueue"}
MAX_MESSAGE = 1 << 20


def socket_path() -> Path:
    """The socket of this installation's resident process (``DAPUZZO_DAEMON_SOCKET`` overrides it)."""
    given = os.environ.get("DAPUZZO_DAEMON_SOCKET")
    if given:
        return Path(given)
    from dapuzzo_nb import __version__

    key = hashlib.sha1(f"{sys.prefix}\0{PACKAGE_DIR}\0{__version__}".encode()).hexdigest()[:12]
    base = os.environ.get("XDG_RUNTIME_DIR") or os.path.join("/tmp", f"dapuzzo_nb-{os.getuid()}")
    return Path(base) / f"dapuzzo_nb-{key}.sock"


def code_fingerprint() -> str:
    """Sizes and modification times of the package's Python files (a change means the resident code is stale)."""
    h = hashlib.sha1()
    for p in sorted(PACKAGE_DIR.rglob("*.py")):
        st = p.stat()
        h.update(f"{p.relative_to(PACKAGE_DIR)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def import_time_env(env) -> dict:
    """The part of an environment that a process reads only at its start (compared between client and resident)."""
    out = {k: v for k, v in env.items() if k.startswith(_IMPORT_TIME_PREFIXES) or k in _IMPORT_TIME_KEYS}
    out.pop("NUMBA_NUM_THREADS", None)
    for k, v in SET_BY_RESIDENT.items():
        if out.get(k) == v:
            out.pop(k)
    out.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # what cli.main sets unless the user did
    return out


def send_line(conn, obj) -> None:
    conn.sendall((json.dumps(obj) + "\n").encode())


# --------------------------------------------------------------------------------------------------- client
def forward(argv) -> int | None:
    """Run ``dapuzzo ARGV`` in the resident process when one serves it; its exit code, or None (run it here)."""
    mode = os.environ.get("DAPUZZO_DAEMON", "auto").strip().lower()
    if mode in ("0", "off", "no", "false", "never"):
        return None
    path = socket_path()
    if not path.exists():
        return _not_served(mode, f"no resident process ({path} does not exist; see 'dapuzzo daemon start')")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(2.0)
        sock.connect(str(path))
        owner = peer_uid(sock)
        if owner != os.getuid():  # never hand streams and environment to a process of another user
            sock.close()
            return _not_served(mode, f"the process listening on {path} belongs to user id {owner}, not to you")
        env = dict(os.environ)
        env.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
        umask = os.umask(0)
        os.umask(umask)
        req = dict(argv=list(argv), cwd=os.getcwd(), env=env, umask=umask)
        fds = [fd if _fd_open(fd) else os.open(os.devnull, os.O_RDWR) for fd in (0, 1, 2)]
        socket.send_fds(sock, [(json.dumps(req) + "\n").encode()], fds)
        sock.settimeout(None)
    except OSError as exc:
        sock.close()
        return _not_served(mode, f"the resident process at {path} does not answer ({exc})")
    return _wait(sock, mode)


def peer_uid(sock) -> int:
    """The user id of the process at the other end of a connected Unix socket (SO_PEERCRED)."""
    import struct

    creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _fd_open(fd: int) -> bool:
    try:
        os.fstat(fd)
        return True
    except OSError:
        return False


def _not_served(mode: str, why: str) -> int | None:
    if mode == "require":
        print(f"dapuzzo: error: DAPUZZO_DAEMON=require, but {why}", file=sys.stderr)
        return 2
    return None


def _wait(sock, mode: str) -> int | None:
    """Relay signals to the forked run and wait for its exit code."""
    child = {"pid": None}
    pending: list[int] = []

    def relay(signum, frame):
        if child["pid"] is None:
            pending.append(signum)
        else:
            try:
                os.kill(child["pid"], signum)
            except ProcessLookupError:
                pass

    old = {s: signal.signal(s, relay) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        f = sock.makefile("r", encoding="utf-8")
        while True:
            try:
                line = f.readline()
            except InterruptedError:
                continue
            if not line:
                print(
                    "dapuzzo: internal error: the resident process's run of this command ended without an exit code "
                    "(killed, or crashed); its log is beside the socket",
                    file=sys.stderr,
                )
                return 70
            msg = json.loads(line)
            if "refused" in msg:
                return _not_served(mode, msg["refused"])
            if "pid" in msg:
                child["pid"] = int(msg["pid"])
                for s in pending:
                    relay(s, None)
                pending.clear()
            if "rc" in msg:
                stats = os.environ.get("DAPUZZO_DAEMON_STATS")
                if stats:
                    Path(stats).write_text(json.dumps(msg))
                return int(msg["rc"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        sock.close()


def control(command: str, path: Path | None = None, timeout_s: float = 5.0) -> dict | None:
    """Send ``stop`` or ``status`` to the resident process; its answer, or None when none answers."""
    path = Path(path) if path is not None else socket_path()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(timeout_s)
        sock.connect(str(path))
        sock.sendall((json.dumps({"control": command}) + "\n").encode())
        line = sock.makefile("r", encoding="utf-8").readline()
        return json.loads(line) if line else None
    except OSError:
        return None
    finally:
        sock.close()
