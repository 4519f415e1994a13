"""Notebook plumbing: live JupyterLab (widgets, clicks, interactive 3-D) or unattended (papermill, nbmake).

In a live session the notebooks show the widgets (ipympl canvases with ``%matplotlib widget``, PyVista
through its trame "server" backend: the kernel renders off screen, the browser shows the images, no
display server and no WebAssembly download — the VTK.wasm client module is kept unloaded); under
papermill / nbmake / nbconvert nobody clicks, so the same cells show static images and every
interactive choice falls back to its parameter or JSON file.

:func:`is_live` decides from the processes that started the kernel: the nearest ancestor that is a
Jupyter server (JupyterLab, Notebook, Voilà) means live, one that is a batch runner (papermill,
pytest/nbmake, nbconvert, nbclient) means unattended; elsewhere (VS Code, other front ends) live. The
environment variable ``DAPUZZO_NOTEBOOK=live|unattended`` overrides it.
"""

from __future__ import annotations

import os

import numpy as np

_SERVERS = (
    "jupyter-lab",
    "jupyter lab",
    "jupyterlab",
    "jupyter-notebook",
    "jupyter notebook",
    "jupyter-server",
    "jupyter_server",
    "jupyter-nbclassic",
    "voila",
)
_BATCH = ("papermill", "pytest", "nbmake", "nbconvert", "nbclient", "py.test")
_state = {"mode": None}


def _ancestry(levels: int = 6) -> list[str]:
    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil comes with ipykernel
        return []
    out = []
    try:
        p = psutil.Process(os.getpid()).parent()
        for _ in range(levels):
            if p is None:
                break
            out.append(" ".join(p.cmdline()).lower())
            p = p.parent()
    except (psutil.Error, OSError):
        pass
    return out


def is_live() -> bool:
    """True in a live notebook front end, False under papermill / nbmake / nbconvert (see the module docstring)."""
    env = os.environ.get("DAPUZZO_NOTEBOOK", "").strip().lower()
    if env in ("live", "unattended"):
        return env == "live"
    try:
        from IPython import get_ipython

        ip = get_ipython()
    except ImportError:
        return False
    if ip is None or not hasattr(ip, "kernel"):
        return False  # not a Jupyter kernel (a script, a terminal IPython)
    for cmd in _ancestry():
        if any(s in cmd for s in _SERVERS):
            return True
        if any(b in cmd for b in _BATCH):
            return False
    return True


def setup(*, matplotlib: bool = True, pyvista: bool = True) -> str:
    """Choose the backends for this kernel: ``%matplotlib widget`` + PyVista "server" when live, inline +
    static otherwise. Returns "live" or "unattended" (also :func:`mode`)."""
    live = is_live()
    _state["mode"] = "live" if live else "unattended"
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    if matplotlib:
        try:
            from IPython import get_ipython

            ip = get_ipython()
            if ip is not None:
                ip.run_line_magic("matplotlib", "widget" if live else "inline")
        except Exception:  # noqa: BLE001 - no ipympl: fall back to inline figures
            _state["mode"] = "unattended"
            live = False
    if pyvista:
        from dapuzzo_nb.viz.scene import prepare_offscreen

        prepare_offscreen()
        if live:
            _no_wasm_client()
        import pyvista as pv

        pv.OFF_SCREEN = True
        pv.set_jupyter_backend("server" if live else "static")
    return _state["mode"]


def _no_wasm_client() -> None:
    """Keep PyVista's trame viewer off its VTK.wasm client (trame-vtklocal): loading that module starts a
    download of the WebAssembly bundle from the internet (no network here, and none at run time). PyVista
    treats the module as optional, so the remote-rendering ("server") view is unaffected."""
    import sys

    if "trame.widgets.vtklocal" not in sys.modules:
        sys.modules["trame.widgets.vtklocal"] = None  # an import of it now raises ImportError


def mode() -> str:
    """ "live" or "unattended" (after :func:`setup`; decided now otherwise)."""
    return _state["mode"] or ("live" if is_live() else "unattended")


def show(widget_object):
    """Display a dapuzzo widget: its ipywidgets UI when live, its figure as a static image otherwise.
    Returns what was displayed."""
    from IPython.display import display

    if mode() == "live" and hasattr(widget_object, "widget"):
        ui = widget_object.widget()
        display(ui)
        return ui
    fig = widget_object.figure() if hasattr(widget_object, "figure") else getattr(widget_object, "fig", None)
    if fig is not None:
        import matplotlib.pyplot as plt

        display(fig)
        plt.close(fig)  # shown once: the inline backend would show it again at the end of the cell
    return fig


def show_live(widget_object):
    """:func:`show` only in a live session (before a long computation that updates the widget)."""
    return show(widget_object) if mode() == "live" else None


def show_static(widget_object):
    """:func:`show` only unattended (after the computation: the picture of the final state)."""
    return show(widget_object) if mode() != "live" else None


def show_plotter(plotter, *, window_size=(640, 480)):
    """Show a PyVista plotter: interactive (trame "server" backend: rendered in the kernel, no display
    server, no WebAssembly download) when live, a static picture otherwise. Returns the viewer / image."""
    if mode() == "live":
        _no_wasm_client()
        return plotter.show(jupyter_backend="server", window_size=list(window_size))
    from IPython.display import Image, display

    img = plotter.screenshot(return_img=True, window_size=list(window_size))
    plotter.close()
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    out = Image(data=buf.tobytes(), format="png")
    display(out)
    return img


def plotter(window_size=(640, 480)):
    """A PyVista plotter for :func:`show_plotter` (off screen: EGL where there is no display)."""
    from dapuzzo_nb.viz.scene import prepare_offscreen

    prepare_offscreen()
    import pyvista as pv

    return pv.Plotter(off_screen=True, window_size=list(window_size))


def rig_plotter(cameras, points_mm=None, *, point_labels=None, size_mm: float | None = None, window_size=(640, 480)):
    """3-D view of a calibrated rig: every camera's viewing pyramid and name, and the reference field
    points (n, 3) [mm] (optionally labelled). size_mm: pyramid depth (default: a third of the mean
    camera distance to the points)."""
    from dapuzzo_nb.viz.scene import camera_actors

    p = plotter(window_size)
    cams = list(cameras)
    pts = None if points_mm is None else np.asarray(points_mm, float).reshape(-1, 3)
    if size_mm is None:
        centre = pts.mean(axis=0) if pts is not None and len(pts) else np.zeros(3)
        size_mm = np.mean([np.linalg.norm(c.projection_centre_mm - centre) for c in cams]) / 3 if cams else 100.0
    camera_actors(p, cams, size_mm=float(size_mm))
    if pts is not None and len(pts):
        p.add_points(pts, color="royalblue", point_size=6, render_points_as_spheres=True)
        if point_labels is not None:
            p.add_point_labels(pts, [str(x) for x in point_labels], font_size=8, point_size=1, shape_opacity=0.3)
    p.add_axes()
    if cams:  # look from behind and above the cameras, a little from the side (derived from the rig itself)
        centre = (
            pts.mean(axis=0) if pts is not None and len(pts) else np.mean([c.projection_centre_mm for c in cams], 0)
        )
        back = np.mean([c.projection_centre_mm for c in cams], axis=0) - centre
        up = np.mean([c.rotation[:, 1] for c in cams], axis=0)
        if np.linalg.norm(back) > 0 and np.linalg.norm(up) > 0:
            back, up = back / np.linalg.norm(back), up / np.linalg.norm(up)
            side = np.cross(up, back)
            p.view_vector(tuple(back + 0.6 * side + 0.5 * up), viewup=tuple(up))
    p.reset_camera()
    return p


def cloud_plotter(cloud, *, scalars: str | None = "sigma", window_size=(640, 480), point_size: float = 3.0):
    """3-D view of a :class:`~dapuzzo_nb.surface.PointCloud`, coloured by σ [mm] (or its colour)."""
    import pyvista as pv

    p = plotter(window_size)
    poly = pv.PolyData(np.asarray(cloud.xyz, float))
    if scalars == "sigma" and getattr(cloud, "sigma", None) is not None:
        poly.point_data["sigma [mm]"] = np.asarray(cloud.sigma, float)
        p.add_mesh(poly, scalars="sigma [mm]", point_size=point_size, render_points_as_spheres=True, cmap="viridis")
    else:
        p.add_mesh(poly, color="wheat", point_size=point_size, render_points_as_spheres=True)
    p.view_xz()
    p.reset_camera()
    return p


__all__ = [
    "cloud_plotter",
    "is_live",
    "mode",
    "plotter",
    "rig_plotter",
    "setup",
    "show",
    "show_live",
    "show_plotter",
    "show_static",
]
