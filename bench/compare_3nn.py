"""The thesis's "3nn" distance against the "3nn-robust" variant (and the local quadric), on clouds with known truth.

Not a timing: the bias of the variant. Each reference point lies on the true surface, so the distances it reports
come from the cloud's noise and structure only. Inputs:

- ``head-grid``: the synthetic dummy head sampled on a regular grid of parallel rays (spacing 0.5 and 1 mm,
  ``synth.validation.truth_cloud``), noise along the true normal 0, 0.01, 0.03 and 0.1 mm; the CMM profiles at
  their true place (no alignment);
- ``row-grid``: a wavy height field sampled in rows 0.3 mm apart along x and 0.6 mm along y (anisotropic, as a
  measured cloud on a tilted surface), noise along z;
- ``demo``: with ``--demo DIR`` the 1-pixel cloud of ``make demo`` (``DIR/chapter6/cloud_1px.ply``) and its CMM
  profiles, aligned by the ICP.

    .venv/bin/python bench/compare_3nn.py --json bench/out/compare_3nn.json [--demo demo_output]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np


def _mean_abs(pd_) -> float:
    return float(np.abs(pd_.distance_mm[pd_.ok]).mean())


def head_grid(rows: list) -> None:
    from dapuzzo_nb.compare import apply_transform, point_distances
    from dapuzzo_nb.synth.head import DummyHead
    from dapuzzo_nb.synth.validation import cmm_reference, truth_cloud

    head = DummyHead()
    ref, _, T = cmm_reference(head, seed=1)
    ref = apply_transform(T, ref)
    for spacing in (0.5, 1.0):
        _, _, truth = truth_cloud(head, spacing, noise_mm=0.0)
        normals = head.normals(truth)
        for noise in (0.0, 0.01, 0.03, 0.1):
            rng = np.random.default_rng(3)
            cloud = truth + normals * rng.normal(0.0, noise, len(truth))[:, None]
            r = {m: _mean_abs(point_distances(ref, cloud, method=m)) for m in ("3nn", "3nn-robust", "quadric")}
            rows.append({"input": "head-grid", "spacing_mm": spacing, "noise_mm": noise, **r})


def row_grid(rows: list) -> None:
    from dapuzzo_nb.compare import point_distances
    from dapuzzo_nb.compare.analytic import wavy_height

    wave = {"amplitude_mm": 2.0, "wavelength_mm": (40.0, 55.0)}
    rng = np.random.default_rng(0)
    X, Y = np.meshgrid(np.arange(0.0, 60.0, 0.3), np.arange(0.0, 50.0, 0.6))
    x, y = X.ravel(), Y.ravel()
    z, _, _ = wavy_height(x, y, **wave)
    qx, qy = rng.uniform(5, 55, 1000), rng.uniform(5, 45, 1000)
    qz, _, _ = wavy_height(qx, qy, **wave)
    ref = np.column_stack([qx, qy, qz])
    for noise in (0.01, 0.03, 0.1):
        cloud = np.column_stack([x, y, z + rng.normal(0.0, noise, x.size)])
        r = {m: _mean_abs(point_distances(ref, cloud, method=m, towards=[0, 0, 1])) for m in ("3nn", "3nn-robust")}
        rows.append({"input": "row-grid", "spacing_mm": "0.3 x 0.6", "noise_mm": noise, **r})


def demo(rows: list, folder: Path) -> None:
    from dapuzzo_nb.compare import compare_cloud_to_reference
    from dapuzzo_nb.surface import read_point_cloud
    from dapuzzo_nb.synth.session import read_cmm_reference

    cloud = read_point_cloud(folder / "chapter6" / "cloud_1px.ply")
    ref, _ = read_cmm_reference(folder / "session")
    first = compare_cloud_to_reference(cloud.xyz, ref, method="3nn")
    r = {"3nn": first.abs_mean_mm}
    for m in ("3nn-robust", "quadric"):
        r[m] = compare_cloud_to_reference(cloud.xyz, ref, method=m, initial_transform=first.transform).abs_mean_mm
    rows.append({"input": "demo 1-pixel cloud", "spacing_mm": round(first.cloud_spacing_mm, 3), "noise_mm": None, **r})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the rows as JSON")
    ap.add_argument("--demo", default=None, help="folder of a finished `make demo` (demo_output)")
    args = ap.parse_args(argv)
    rows: list = []
    head_grid(rows)
    row_grid(rows)
    if args.demo:
        demo(rows, Path(args.demo))
    print(f"{'input':<20} {'spacing':>10} {'noise':>6} {'3nn':>8} {'robust':>8} {'ratio':>6} {'quadric':>8}  [mm]")
    for r in rows:
        r["ratio_3nn_to_robust"] = r["3nn"] / r["3nn-robust"]
        q = f"{r['quadric']:8.4f}" if "quadric" in r else " " * 8
        noise = "" if r["noise_mm"] is None else f"{r['noise_mm']:g}"
        print(
            f"{r['input']:<20} {r['spacing_mm']!s:>10} {noise:>6} {r['3nn']:8.4f} {r['3nn-robust']:8.4f} "
            f"{r['ratio_3nn_to_robust']:6.2f} {q}"
        )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        payload = {"rows": rows, "load_average": os.getloadavg()}
        Path(args.json).write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
