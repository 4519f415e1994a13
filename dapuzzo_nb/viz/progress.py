"""Progress display that works in JupyterLab, a terminal and papermill logs alike (anchors.md §5)."""

from __future__ import annotations

import sys
import time


def _in_papermill() -> bool:
    return "papermill" in sys.modules


def progress(iterable=None, total: int | None = None, desc: str = "", disable: bool = False, every_s: float = 5.0):
    """Wrap ``iterable`` with tqdm.auto, or print plain lines (under papermill or without a tty)."""
    if disable:
        return iterable if iterable is not None else _Null()
    if not _in_papermill():
        try:
            from tqdm.auto import tqdm

            return tqdm(iterable, total=total, desc=desc, leave=False)
        except ImportError:  # pragma: no cover
            pass
    return _TextProgress(iterable, total, desc, every_s)


class _Null:
    def update(self, n=1):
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
            tot = f"/{self.total}" if self.total else ""
            print(f"{self.desc}: {self.n}{tot} ({now - self._t0:.1f} s)", file=sys.stderr, flush=True)

    def set_postfix_str(self, s):
        pass

    def close(self):
        pass
