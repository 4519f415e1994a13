"""Progress display that works in JupyterLab, a terminal and papermill logs alike (anchors.md §5).

Bars and plain progress lines go to stderr (stdout may carry a result, e.g. ``--json -``).
:class:`StageProgress` is one bar over the stages of a run (each with a share of the bar), so that it
moves with the work: ``bar.stage("seeds", 0.5)`` puts it half-way through the "seeds" stage.
"""

from __future__ import annotations

import sys
import time


def _in_papermill() -> bool:
    return "papermill" in sys.modules


def _interactive(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def progress(iterable=None, total: int | None = None, desc: str = "", disable: bool = False, every_s: float = 5.0):
    """Wrap ``iterable`` with tqdm.auto (a terminal, a Jupyter kernel), or print plain lines to stderr every
    ``every_s`` seconds (under papermill, or when stderr is a file or a pipe)."""
    if disable:
        return iterable if iterable is not None else _Null()
    if not _in_papermill() and (_interactive(sys.stderr) or "ipykernel" in sys.modules):
        try:
            from tqdm.auto import tqdm

            return tqdm(iterable, total=total, desc=desc, leave=False)
        except ImportError:  # pragma: no cover
            pass
    return _TextProgress(iterable, total, desc, every_s)


class _Null:
    def update(self, n=1):
        pass

    def set_description(self, desc):
        pass

    def close(self):
        pass

    def set_postfix_str(self, s):
        pass


class _TextProgress:
    def __init__(self, iterable, total, desc, every_s):
        self.iterable = iterable
        self.total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        self.desc = desc
        self.every_s = every_s
        self.n = 0
        self._t0 = self._last = time.monotonic()

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)
        self.close()

    def update(self, n=1):
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            self._print(now)

    def _print(self, now):
        tot = f"/{self.total}" if self.total else ""
        print(f"{self.desc}: {self.n}{tot} ({now - self._t0:.1f} s)", file=sys.stderr, flush=True)

    def set_postfix_str(self, s):
        pass

    def set_description(self, desc):
        """A new description (a new stage of :class:`StageProgress`) is printed at once: a long stage that does not
        move the bar (numba compiling on a first run) is named in the log while it runs."""
        if desc != self.desc:
            self.desc = desc
            self._print(time.monotonic())

    def close(self):
        pass


class StageProgress:
    """One bar of ``total`` steps (default 100) over named stages with weights (any positive numbers, scaled to
    the bar): ``stage(name, fraction)`` moves the bar to the start of that stage plus ``fraction`` of it (never
    backwards) and shows the stage's name; ``close()`` completes it."""

    def __init__(self, weights: dict, desc: str = "", disable: bool = False, total: int = 100):
        if not weights or any(not w > 0 for w in weights.values()):
            raise ValueError(f"StageProgress: weights must be positive, got {weights}")
        s = float(sum(weights.values()))
        self.total = int(total)
        self.start, self.width, acc = {}, {}, 0.0
        for name, w in weights.items():
            self.start[name] = acc / s * self.total
            self.width[name] = w / s * self.total
            acc += w
        self.desc = desc
        self.done = 0
        self.current = None
        self.bar = progress(total=self.total, desc=desc, disable=disable)

    def stage(self, name: str, fraction: float = 0.0) -> None:
        if name not in self.start:
            raise ValueError(f"StageProgress: unknown stage {name!r}")
        f = min(1.0, max(0.0, float(fraction)))
        pos = int(self.start[name] + f * self.width[name])
        changed = name != self.current
        if changed:
            self.current = name
            if hasattr(self.bar, "set_description"):
                self.bar.set_description(f"{self.desc}: {name}" if self.desc else name)
        if pos > self.done or changed:  # a new stage is shown even where the bar does not move
            self.bar.update(max(0, pos - self.done))
            self.done = max(self.done, pos)

    def close(self, complete: bool = True) -> None:
        """Fill the bar (``complete``; not when the run failed) and close it."""
        if complete and self.done < self.total:
            self.bar.update(self.total - self.done)
            self.done = self.total
        self.bar.close()
