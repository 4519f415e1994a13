"""Safe files: atomic writes, an append-only chunk log that survives a kill, and output locks.

- :func:`atomic_write`: write to a temporary file in the same folder and rename it over the target when
  complete, so a kill, a full disk or an exception never leaves a half-written file (the previous file, if
  any, stays intact until the rename).
- :class:`ChunkLog`: incremental results (rows of float64) appended chunk by chunk; every chunk carries its
  length, so a run killed while writing loses at most the chunk in progress (:func:`read_chunk_log` stops at a
  truncated chunk). Used for the partial results of long runs, which a resumed run reads back.
- :class:`OutputLock`: a lock file beside an output; a second run on the same output is refused while the
  first is alive (a lock left by a dead process is taken over).
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

_MAGIC = b"DPZLOG1\n"
_CHUNK = b"CHNK"


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


#: the process's umask, read once (os.umask can only be read by setting it)
_UMASK = _umask()


def _file_mode(path: Path) -> int:
    """The permissions the file would get if written in place: the existing target's, else 0o666 & ~umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_UMASK


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Context manager: ``with atomic_write(p) as f: f.write(...)`` (``mode`` "wb" or "w"); with ``mode=None``
    it yields the temporary *path* instead of an open file (for writers that take a file name). The target is
    replaced only when the block completes; it gets the permissions a plain write would give it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(tmp)
    try:
        os.chmod(tmp, _file_mode(path))
        if mode is None:
            os.close(fd)
            yield tmp
        else:
            with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)
    return Path(path)


class ChunkLog:
    """Append-only log of float64 rows with ``n_columns`` columns and a JSON header (see the module docstring).

    ``ChunkLog(path, header, n_columns)`` creates (or, with ``resume=True`` and the same header, continues) the
    log; :meth:`append` writes one chunk and flushes it to disk.
    """

    def __init__(self, path, header: dict, n_columns: int, *, resume: bool = False):
        self.path = Path(path)
        self.n_columns = int(n_columns)
        self.header = dict(header, n_columns=self.n_columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume and self.path.exists():
            old, _ = iter_chunk_log(self.path)  # the header only (the rows are not read)
            if old != self.header:
                raise InputError(f"{self.path}: partial results of another run (its header differs); delete it")
            self._truncate_to_valid()
            self._f = open(self.path, "ab")
        else:
            self._f = open(self.path, "wb")
            raw = json.dumps(self.header, sort_keys=True).encode()
            self._f.write(_MAGIC + struct.pack("<q", len(raw)) + raw)
            self._sync()

    def _truncate_to_valid(self):
        end = _valid_end(self.path)
        with open(self.path, "r+b") as f:
            f.truncate(end)

    def _sync(self):
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, rows, sync: bool = True) -> int:
        """Append rows (n, n_columns) as one chunk (written from the array's memory, not copied); returns n.
        sync=False leaves the flush to the disk to a later :meth:`sync` (several chunks, one sync)."""
        a = np.ascontiguousarray(rows, dtype="<f8").reshape(-1, self.n_columns)
        if len(a):
            self._f.write(_CHUNK + struct.pack("<q", len(a)))
            self._f.write(memoryview(a).cast("B"))
            if sync:
                self._sync()
        return len(a)

    def sync(self) -> None:
        """Flush the appended chunks to the disk."""
        self._sync()

    def close(self):
        if not self._f.closed:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _read_header(f, path) -> tuple[dict, int]:
    if f.read(len(_MAGIC)) != _MAGIC:
        raise InputError(f"{path}: not a dapuzzo_nb partial-results file")
    (n,) = struct.unpack("<q", f.read(8))
    header = json.loads(f.read(n).decode())
    return header, len(_MAGIC) + 8 + n


def _valid_end(path) -> int:
    """Byte offset after the last complete chunk."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        header, pos = _read_header(f, path)
        row = 8 * int(header["n_columns"])
        while pos + 12 <= size:
            f.seek(pos)
            tag = f.read(4)
            (n,) = struct.unpack("<q", f.read(8))
            if tag != _CHUNK or n < 0 or pos + 12 + n * row > size:
                break
            pos += 12 + n * row
    return pos


def truncate_chunk_log(path, n_chunks: int) -> None:
    """Keep only the first ``n_chunks`` complete chunks of the log at ``path`` (a resumed run drops what it wrote
    after its last saved state)."""
    path = Path(path)
    end = _valid_end(path)
    with open(path, "rb") as f:
        header, pos = _read_header(f, path)
        row = 8 * int(header["n_columns"])
        kept = 0
        while pos < end and kept < n_chunks:
            f.seek(pos + 4)
            (n,) = struct.unpack("<q", f.read(8))
            pos += 12 + n * row
            kept += 1
    if kept < n_chunks:
        raise InputError(f"{path}: holds {kept} complete chunks, {n_chunks} expected (partial results damaged)")
    with open(path, "r+b") as f:
        f.truncate(pos)


def iter_chunk_log(path):
    """(header, an iterator over the rows (n, n_columns) of each complete chunk of the log at ``path``, in the
    order written): one chunk in memory at a time, for logs that grow with a sequence."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: partial-results file not found")
    end = _valid_end(path)
    with open(path, "rb") as f:
        header, start = _read_header(f, path)
    ncol = int(header["n_columns"])

    def chunks():
        pos = start
        with open(path, "rb") as f:
            f.seek(pos)
            while pos < end:
                f.read(4)
                (n,) = struct.unpack("<q", f.read(8))
                yield np.frombuffer(f.read(8 * ncol * n), dtype="<f8").reshape(n, ncol)
                pos += 12 + 8 * ncol * n

    return header, chunks()


def read_chunk_log(path) -> tuple[dict, np.ndarray]:
    """(header, rows (n, n_columns)) of every complete chunk of the log at ``path``."""
    header, chunks = iter_chunk_log(path)
    parts = list(chunks)
    rows = np.concatenate(parts) if parts else np.zeros((0, int(header["n_columns"])))
    return header, rows


class OutputLock:
    """``with OutputLock(out):`` — a ``<out>.lock`` file holding this process's id; refuses (InputError) while
    another live process holds it; a lock of a dead process is taken over."""

    def __init__(self, path):
        self.target = Path(path)
        self.path = self.target.with_name(self.target.name + ".lock")
        self._held = False

    def __enter__(self):
        self.target.parent.mkdir(parents=True, exist_ok=True)
        holder = try_lock_file(self.path)
        if holder is None:
            self._held = True
            return self
        if holder:
            raise InputError(
                f"{self.target}: another dapuzzo run (process {holder}) is writing this output; wait for it or "
                f"choose another output (lock file {self.path})"
            )
        raise InputError(f"{self.target}: could not take the lock file {self.path}")

    def __exit__(self, *exc):
        if self._held:
            with contextlib.suppress(OSError):
                self.path.unlink()
            self._held = False


def try_lock_file(path) -> int | None:
    """Create the lock file ``path`` holding this process's id (exclusively); a lock of a process that no longer
    runs is taken over. Returns None when this process holds it now, else the id of the live process that holds it
    (0: it could not be taken). Other errors of the file system are raised."""
    path = Path(path)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid = _lock_pid(path)
            if pid is not None and pid != os.getpid() and _alive(pid):
                return pid
            with contextlib.suppress(OSError):
                path.unlink()
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return None
    return 0


def _lock_pid(path) -> int | None:
    try:
        return int(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def same_file(a, b) -> bool:
    """True when paths ``a`` and ``b`` name the same file (resolved; also when neither exists yet)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return pa.resolve() == pb.resolve()


__all__ = [
    "atomic_write",
    "write_text_atomic",
    "ChunkLog",
    "read_chunk_log",
    "truncate_chunk_log",
    "OutputLock",
    "try_lock_file",
    "same_file",
]
