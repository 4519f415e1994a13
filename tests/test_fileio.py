"""Safe files (dapuzzo_nb.fileio): atomic writes, the crash-safe chunk log, output locks."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import (
    ChunkLog,
    OutputLock,
    atomic_write,
    iter_chunk_log,
    read_chunk_log,
    same_file,
    write_text_atomic,
)


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    p = tmp_path / "out.txt"
    write_text_atomic(p, "old")
    with pytest.raises(RuntimeError):
        with atomic_write(p, "w") as f:
            f.write("half")
            raise RuntimeError("disk full")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["out.txt"]  # no temporary file left behind
    with atomic_write(p, None) as tmp:  # writers that take a file name
        assert tmp.parent == p.parent and tmp != p
        tmp.write_text("new")
    assert p.read_text() == "new"


def test_chunk_log_survives_a_torn_chunk_and_resumes(tmp_path):
    p = tmp_path / "run.partial"
    rows = np.arange(60, dtype=float).reshape(20, 3)
    with ChunkLog(p, {"run": 1}, 3) as log:
        log.append(rows[:5])
        log.append(rows[5:12])
    with open(p, "ab") as f:  # a kill in the middle of the next chunk
        f.write(b"CHNK" + (8).to_bytes(8, "little") + rows[12:14].tobytes()[:20])
    header, back = read_chunk_log(p)
    assert header == {"run": 1, "n_columns": 3} and np.array_equal(back, rows[:12])
    with ChunkLog(p, {"run": 1}, 3, resume=True) as log:  # continues after the last complete chunk
        log.append(rows[12:])
    assert np.array_equal(read_chunk_log(p)[1], rows)
    with pytest.raises(InputError, match="another run"):
        ChunkLog(p, {"run": 2}, 3, resume=True)
    # read chunk by chunk (the tracker's finalize: memory bounded by a frame, not the sequence), unsynced appends
    # of one flush included, and the frames of a frame-major log grouped across chunks
    with ChunkLog(p, {"run": 1}, 3, resume=True) as log:
        log.append(rows[:2], sync=False)
        log.append(rows[2:4], sync=False)
        log.sync()
    header, chunks = iter_chunk_log(p)
    parts = list(chunks)
    assert [len(c) for c in parts] == [5, 7, 8, 2, 2] and np.array_equal(np.concatenate(parts[:3]), rows)
    from dapuzzo_nb.tracking.storage import _frame_blocks

    framed = np.c_[np.repeat([3, 4, 4, 5], [2, 1, 3, 2]), np.zeros(8)]
    blocks = list(_frame_blocks([framed[:2], framed[2:3], framed[3:7], framed[7:]], 0))
    assert [(f, len(r)) for f, r in blocks] == [(3, 2), (4, 4), (5, 2)]
    (tmp_path / "junk").write_bytes(b"not a log")
    with pytest.raises(InputError, match="not a dapuzzo_nb partial"):
        read_chunk_log(tmp_path / "junk")


def test_output_lock_refuses_a_second_live_run_and_takes_over_a_dead_one(tmp_path):
    out = tmp_path / "cloud.ply"
    with OutputLock(out):
        child = subprocess.run(
            [sys.executable, "-c", f"from dapuzzo_nb.fileio import OutputLock\nOutputLock({str(out)!r}).__enter__()"],
            capture_output=True,
            text=True,
        )
        assert child.returncode != 0 and "another dapuzzo run" in child.stderr
    assert not (tmp_path / "cloud.ply.lock").exists()
    # a lock left by a process that no longer exists is taken over
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "cloud.ply.lock").write_text(str(dead.pid))
    with OutputLock(out):
        assert (tmp_path / "cloud.ply.lock").read_text() == str(os.getpid())


def test_same_file(tmp_path):
    a = tmp_path / "a.txt"
    a.write_text("x")
    assert same_file(a, tmp_path / "." / "a.txt") and not same_file(a, tmp_path / "b.txt")
