"""Every numba kernel of the package declares its floating-point flags. Without ``fastmath=`` a function takes the
flags of the caller that first compiles it (numba's behaviour): a helper first reached from a fastmath kernel is
compiled with contraction (FMA) and reassociation, from Python or a plain kernel without, so results depended on
which command filled the cache first (bit differences of 1e-16 that the cache then kept)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dapuzzo_nb"


def test_every_njit_declares_fastmath():
    missing = []
    for p in sorted(PACKAGE.rglob("*.py")):
        for k, line in enumerate(p.read_text().splitlines(), 1):
            if re.search(r"@(numba\.)?njit\b", line) and "fastmath=" not in line:
                missing.append(f"{p.relative_to(PACKAGE.parent)}:{k}: {line.strip()}")
    assert not missing, "\n".join(missing)


_PROBE = """
import sys, numpy as np
from numba import njit
from dapuzzo_nb.matching import lsm_core as C
@njit(fastmath={"reassoc", "contract", "nsz"})
def through_a_fastmath_caller(N, b, a, L, x, m):
    return C.solve_adaptive(N, b, a, 0.0975, L, x, m)
rng = np.random.default_rng(0)
A = rng.normal(size=(14, 40)); N = A @ A.T; b = rng.normal(size=14)
L = np.zeros((14, 14)); x = np.zeros(14)
if sys.argv[1] == "caller":
    through_a_fastmath_caller(N, b, np.ones(14), L, x, 14)
C.solve_adaptive(N, b, np.ones(14), 0.0975, L, x, 14)
print(repr(x.tolist()))
"""


def test_a_helper_does_not_take_the_flags_of_its_first_caller():
    outs = []
    for first in ("caller", "direct"):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            r = subprocess.run(
                [sys.executable, "-c", _PROBE, first], capture_output=True, text=True, env=env, timeout=300
            )
            assert r.returncode == 0, r.stderr
            outs.append(r.stdout.strip().splitlines()[-1])
    assert outs[0] == outs[1]
