"""The region heaps of the dense growing (:mod:`dapuzzo_nb.matching.growing`): one array-backed binary min-heap per
Voronoi region, keyed by the LSM σ of the matched parent (the best-quality points are expanded first), all
regions' heaps in three flat arrays (cost, node, parent) with an offset, a size and a capacity per region.
"""

from __future__ import annotations

from collections import namedtuple

from numba import njit

#: the region heaps: cost, node, parent (flat arrays), off / size / cap per region
Heaps = namedtuple("Heaps", ["cost", "node", "parent", "off", "size", "cap"])


@njit(nogil=True, inline="always", fastmath=False)
def _put(hc, hn, hp, at, cost, node, parent):
    """Entry ``at`` of the flat heap arrays := (cost, node, parent)."""
    hc[at] = cost
    hn[at] = node
    hp[at] = parent


@njit(cache=True, nogil=True, fastmath=False)
def heap_push(hc, hn, hp, off, size, cap, cost, node, parent):
    """Insert (cost, node, parent) into the heap at ``off`` of ``size`` entries (room for ``cap``); returns the new
    size (unchanged when full)."""
    i = size
    if i >= cap:
        return size
    while i > 0:
        p = (i - 1) // 2
        if hc[off + p] <= cost:
            break
        _put(hc, hn, hp, off + i, hc[off + p], hn[off + p], hp[off + p])
        i = p
    _put(hc, hn, hp, off + i, cost, node, parent)
    return size + 1


@njit(cache=True, nogil=True, fastmath=False)
def heap_pop(hc, hn, hp, off, size):
    """Remove the minimum (read by the caller at index off before the call); returns the new size."""
    size -= 1
    if size <= 0:
        return 0
    c = hc[off + size]
    nd = hn[off + size]
    pa = hp[off + size]
    i = 0
    while True:
        l = 2 * i + 1
        if l >= size:
            break
        r = l + 1
        m = l
        if r < size and hc[off + r] < hc[off + l]:
            m = r
        if hc[off + m] >= c:
            break
        _put(hc, hn, hp, off + i, hc[off + m], hn[off + m], hp[off + m])
        i = m
    _put(hc, hn, hp, off + i, c, nd, pa)
    return size


__all__ = ["Heaps", "heap_push", "heap_pop"]
