"""Shared fixtures: small synthetic sessions rendered once per test process."""

from __future__ import annotations

import os

import pytest

# the tests' dapuzzo commands run in their own processes, never in a resident process a developer started
# (tests/test_cli_resident.py starts its own on a private socket)
os.environ["DAPUZZO_DAEMON"] = "0"


@pytest.fixture(scope="session")
def head_sequence(tmp_path_factory):
    """A 5-frame sequence of the nodding dummy head, validation triplet at 0.4 scale (256×192), skin texture glued
    to the material points (no projection), noise 2 grey: (session folder, first frame's measured cloud path)."""
    from dapuzzo_nb.pipeline import measure_session
    from dapuzzo_nb.surface import write_point_cloud
    from dapuzzo_nb.synth.render import tracking_skin
    from dapuzzo_nb.synth.session import write_dummy_head_session

    root = tmp_path_factory.mktemp("head_sequence")
    s = write_dummy_head_session(
        root / "session", scale=0.4, frames=5, projection=False, settings=tracking_skin(0.4), motion="nod", seed=3
    )
    m = measure_session(s, frame=0, step=2)
    cloud = root / "frame0.ply"
    write_point_cloud(cloud, m.cloud)
    return s, cloud


@pytest.fixture(scope="session")
def bench():
    """The scripts of bench/ as modules: ``bench("track")`` is bench/track.py (registered as ``bench_track``)."""
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "bench"

    def load(name: str):
        key = f"bench_{name}"
        if key not in sys.modules:
            spec = importlib.util.spec_from_file_location(key, root / f"{name}.py")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[key] = mod
            spec.loader.exec_module(mod)
        return sys.modules[key]

    return load
