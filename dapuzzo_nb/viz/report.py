"""JSON and self-contained HTML reports of a comparison with a CMM reference (thesis §6.4).

The HTML holds the summary, table 6.2, the tolerance bands, the consistency check (§6.5) when
given, any extra tables, and figs. 6.13–6.15 embedded as base64 PNG (no external files).
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.compare.distances import viewing_side
from dapuzzo_nb.compare.pipeline import ComparisonResult
from dapuzzo_nb.compare.stats import table_6_2, tolerance_bands
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import write_text_atomic
from dapuzzo_nb.viz.deviation import deviation_image, error_histogram, png_bytes


def _clean(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def write_json(path, result: ComparisonResult, *, per_point: bool = False, extra: dict | None = None) -> Path:
    """Write the result summary (and per-point distances with ``per_point``) as JSON; NaN → null."""
    data = result.to_dict(per_point=per_point)
    if extra:
        data.update(extra)
    p = Path(path)
    try:
        write_text_atomic(p, json.dumps(_clean(data), indent=2, allow_nan=False))
    except OSError as exc:
        raise InputError(f"{p}: cannot write the JSON report ({exc.strerror or exc})") from None
    return p


def summary_table(result: ComparisonResult) -> pd.DataFrame:
    """The main numbers of a comparison as a one-column DataFrame (mm unless named otherwise)."""
    rows = [
        ("distance method", result.method),
        ("reference points", result.n_reference),
        ("used (inside the overlap)", result.n_used),
        ("outside the cloud", result.n_outside),
        ("degenerate support", result.n_degenerate),
        ("cloud points", result.cloud_points),
        ("cloud spacing l [mm]", round(result.cloud_spacing_mm, 4)),
        (f"facet error e (r = {result.curvature_radius_mm:g} mm) [mm]", round(result.facet_error_mm, 5)),
        ("alignment RMS [mm]", round(result.alignment_rms_mm, 4)),
        ("alignment average error [mm]", round(result.alignment_mean_abs_mm, 4)),
        (
            "ICP iterations (converged)",
            f"{result.alignment_iterations} ({'yes' if result.alignment_converged else 'no'})",
        ),
        ("cloud roughness [mm]", round(result.cloud_roughness_mm, 5)),
        ("reference points off the cloud's surface [%]", round(100 * result.outlier_share, 1)),
        ("fit problems", "; ".join(result.problems) or "none"),
    ]
    return pd.DataFrame(rows, columns=["quantity", "value"]).set_index("quantity")


def _img_tag(obj, alt: str) -> str:

    b64 = base64.b64encode(png_bytes(obj)).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}"/>'
        f"<figcaption>{html.escape(alt)}</figcaption></figure>"
    )


def write_report(
    path,
    result: ComparisonResult,
    *,
    title: str = "Comparison with the CMM reference",
    tables: dict | None = None,
    figures: dict | None = None,
    colour_map: bool = True,
    consistency: pd.DataFrame | None = None,
    cloud_xyz=None,
) -> Path:
    """Write a self-contained HTML report: summary, table 6.2, tolerance bands, ``consistency``
    (§6.5), ``tables`` ({caption: DataFrame}), figs. 6.13/6.14 histograms, the fig. 6.15 colour map
    of the deviations on the aligned reference points (over the grey ``cloud_xyz`` when given), and
    ``figures`` ({caption: figure or RGB})."""
    import matplotlib.pyplot as plt

    ok = result.valid
    d = result.distances_mm[ok]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #bbb;padding:.2em .6em;text-align:right}img{max-width:100%}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<p>Thesis section 6.3–6.4 (D'Apuzzo 2003). Distances are signed 'measured minus reference' along the"
        " measured surface normal towards the cameras, in mm.</p>",
        "<h2>Summary</h2>",
        summary_table(result).to_html(),
        "<h2>Distance reference data to measured data (table 6.2)</h2>",
        table_6_2(d).round(3).to_html(),
        "<h2>Tolerance bands</h2>",
        tolerance_bands(d).round(2).to_html(),
    ]
    if consistency is not None:
        parts += ["<h2>Consistency (section 6.5)</h2>", consistency.round(3).to_html()]
    for cap, df in (tables or {}).items():
        parts += [f"<h2>{html.escape(str(cap))}</h2>", df.to_html()]
    parts.append("<h2>Figures</h2>")
    for absolute in (False, True):
        fig = error_histogram(d, absolute=absolute)
        parts.append(
            _img_tag(fig, "Absolute error distribution (fig. 6.14)" if absolute else "Error distribution (fig. 6.13)")
        )
        plt.close(fig)
    if colour_map:
        img = deviation_image(
            result.reference_aligned_mm[ok], d, view_direction=_view_of(result), backdrop_mm=cloud_xyz
        )
        parts.append(_img_tag(img, "Deviation of the measured surface at the reference points (fig. 6.15)"))
    for cap, obj in (figures or {}).items():
        parts.append(_img_tag(obj, str(cap)))
    parts.append("</body></html>")
    p = Path(path)
    try:
        write_text_atomic(p, "\n".join(parts))
    except OSError as exc:
        raise InputError(f"{p}: cannot write the HTML report ({exc.strerror or exc})") from None
    return p


def _view_of(result: ComparisonResult) -> np.ndarray:
    """Mean direction from the reference points to their feet flipped to the viewer: the best-fit
    normal of the aligned reference, pointing to the convex side."""

    pts = result.reference_aligned_mm[result.valid]
    return viewing_side(pts) if len(pts) >= 6 else np.array([0.0, 0.0, 1.0])
