"""Writing a :class:`~dapuzzo_nb.calibration.core.CalibrationResult`: calibration.toml, OpenCV, OpenPTV, HTML report."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

from dapuzzo_nb.camera import to_opencv, write_calibration


def write_result_toml(result, path) -> Path:
    """``calibration.toml`` (anipose layout, thesis extras) with σ̂0 and the per-camera σ in the extras."""
    cams = []
    for cam in result.cameras:
        p = result.parameters[result.parameters.camera == cam.name]
        sig = {f"sigma_{r.parameter}": float(r.sigma) for r in p.itertuples() if r.estimated and np.isfinite(r.sigma)}
        cams.append(cam.replace(extra={**cam.extra, **sig}))
    meta = {
        "adjusted": True,
        "error": float(result.sigma0_px),
        "sigma0_px": float(result.sigma0_px),
        "sigma0_um": float(result.sigma0_um),
        "target": result.target,
        "redundancy": int(result.redundancy),
    }
    return write_calibration(path, cams, metadata=meta)


def write_opencv(result, folder) -> list[Path]:
    """One ``<camera>.yml`` (cv2.FileStorage: K, dist, R, t, size) and one ``cameras_opencv.npz``."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    arrays = {}
    for cam in result.cameras:
        o = to_opencv(cam)
        p = folder / f"{cam.name}.yml"
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        fs.write("image_size", np.array(cam.size, np.int32))
        fs.write("K", o.K)
        fs.write("dist", o.dist.reshape(1, -1))
        fs.write("R", o.R)
        fs.write("t", o.t.reshape(3, 1))
        fs.release()
        out.append(p)
        for k, v in (("K", o.K), ("dist", o.dist), ("R", o.R), ("t", o.t), ("size", np.array(cam.size))):
            arrays[f"{cam.name}_{k}"] = v
    npz = folder / "cameras_opencv.npz"
    np.savez(npz, names=np.array([c.name for c in result.cameras]), **arrays)
    out.append(npz)
    return out


def write_openptv_all(result, folder) -> tuple[list[Path], str]:
    """``<camera>.ori`` / ``<camera>.addpar`` via :func:`dapuzzo_nb.camera.openptv.write_openptv` when present."""
    try:
        from dapuzzo_nb.camera.openptv import write_openptv
    except ImportError:
        return [], "OpenPTV export skipped: dapuzzo_nb.camera.openptv.write_openptv not available"
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for cam in result.cameras:
        ori, add = folder / f"{cam.name}.ori", folder / f"{cam.name}.addpar"
        write_openptv(cam, ori, add)
        out += [ori, add]
    return out, f"OpenPTV files written to {folder}"


def residual_figure(result, max_cameras: int = 6):
    """Matplotlib figure: residual vectors (scaled up) over each image frame, one panel per camera."""
    import matplotlib.pyplot as plt

    r = result.residuals[result.residuals.used]
    cams = result.cameras[:max_cameras]
    fig, axes = plt.subplots(1, len(cams), figsize=(3.6 * len(cams), 3.0), squeeze=False)
    for ax, cam in zip(axes[0], cams):
        d = r[r.camera == cam.name]
        scale = 0.05 * cam.size[0] / max(np.percentile(np.hypot(d.du, d.dv), 95), 1e-6) if len(d) else 1.0
        ax.quiver(d.u, d.v, d.du * scale, -d.dv * scale, angles="xy", scale_units="xy", scale=1, width=0.003)
        ax.set_xlim(0, cam.size[0])
        ax.set_ylim(cam.size[1], 0)
        ax.set_aspect("equal")
        rms = float(np.sqrt(np.mean(d.du**2 + d.dv**2))) if len(d) else float("nan")
        ax.set_title(f"{cam.name}: RMS {rms:.3f} px, vectors x{scale:.0f}", fontsize=8)
    fig.tight_layout()
    return fig


def _residual_plot_png(result) -> str:
    import matplotlib.pyplot as plt

    fig = residual_figure(result)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def write_report(result, path) -> Path:
    """A self-contained HTML report: summary, parameter table with σ, camera pairs (baseline, relative
    orientation, epipolar error), correlations, residuals per image, check points, skipped images with
    their reasons, residual vector plot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    parts = [
        "<html><head><meta charset='utf-8'><title>dapuzzo calibration</title>",
        "<style>body{font-family:sans-serif;font-size:13px} table{border-collapse:collapse} "
        "td,th{border:1px solid #ccc;padding:2px 6px}</style></head><body>",
        "<h1>Calibration report</h1><pre>" + html.escape(result.summary()) + "</pre>",
        "<h2>Parameters (value, σ)</h2>" + result.parameters.to_html(index=False, float_format=lambda v: f"{v:.6g}"),
        "<h2>Camera pairs (baseline, relative orientation camera a → b as OpenCV stereoCalibrate's R, T; "
        "epipolar error of the points both see)</h2>"
        + (
            result.stereo.to_html(index=False, float_format=lambda v: f"{v:.6g}")
            if len(getattr(result, "stereo", ()))
            else "<p>one camera</p>"
        ),
        "<h2>Strongly correlated parameters (|ρ| &gt; 0.9)</h2>"
        + (result.correlations.to_html(index=False) if len(result.correlations) else "<p>none</p>"),
        "<h2>Residuals per image</h2>" + result.per_image().to_html(index=False, float_format=lambda v: f"{v:.4f}"),
        "<h2>Check points</h2>"
        + (result.check_points.to_html(index=False) if len(result.check_points) else "<p>none held out</p>"),
        "<h2>Skipped images</h2>" + (result.skipped.to_html(index=False) if len(result.skipped) else "<p>none</p>"),
        f"<h2>Residual vectors</h2><img src='data:image/png;base64,{_residual_plot_png(result)}'/>",
        "</body></html>",
    ]
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
