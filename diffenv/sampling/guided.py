"""Inverting a discrete cumulative distribution in a few gathers: a guide table.

Sampling a piecewise-constant distribution means finding, for a uniform u, the first entry
of its cumulative table above u. A plain binary search costs ⌈log₂ n⌉ dependent gathers per
sample. The *guide table* of Chen & Asau ("On generating random variates from an empirical
distribution", AIIE Transactions 6(2), 1974; also Devroye, "Non-Uniform Random Variate
Generation", 1986, §III.2.4) stores, for each of M equal bins of u, the first entry above the
bin's start; a sample then searches only between the guides of its bin and the next. With
M ≥ n the range is short for any distribution without many tiny entries crowded into one bin,
and the number of halvings it needs is measured when the table is built, so a kernel runs a
fixed, usually small, number of gathers (1–3 for a sun's cells instead of 11). The table's
size enters a kernel as data (opaque values), not as literals, so a distribution whose size
changes (a fitted sun) reuses the compiled kernel while its number of halvings stays put.

The search is the same inverse-cdf map as a binary search (monotone in u), so stratified
(low-discrepancy) u stay stratified; only the cost changes.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks

__all__ = ["GuidedCdf", "MAX_BINS", "lower_bound"]

#: At most this many guide bins (4 MiB of indices); larger tables get longer searches.
MAX_BINS = 1 << 20


class GuidedCdf:
    """A non-decreasing cumulative table in [0, 1] and its guide table.

    Args:
        cdf (mi.Float | numpy.ndarray): ``count`` ≥ 1 non-decreasing entries, the last one
            (close to) 1 (float32).

    Attributes:
        count (int): entries of the table.
        bins (int): guide bins (a power of two ≥ count, at most :data:`MAX_BINS`).
        steps (int): halvings of every search (the longest guide range, measured at
            build).
    """

    #: Never modified after it is built: a frozen render describes it once
    #: (diffenv.render.frozen).
    _diffenv_stable = True

    def __init__(self, cdf):
        # Built on the host: the table is short (a sun's cells, or a grid's rows), and each
        # Dr.Jit reduction or search here would be a kernel of its own to compile, most of a
        # first render's time. The search at build is np.searchsorted, which finds what
        # :func:`lower_bound` finds on a non-decreasing table (the count of entries ≤ u).
        values = np.asarray(cdf, dtype=np.float32).ravel()
        self.count = _checks.count("GuidedCdf()", "len(cdf)", values.size)
        self.cdf = mi.Float(values)
        self.bins = min(1 << max(self.count - 1, 0).bit_length(), MAX_BINS)
        starts = np.arange(self.bins + 1, dtype=np.float32) * np.float32(1.0 / self.bins)
        guide = np.minimum(np.searchsorted(values, starts, side="right"), self.count - 1)
        self.guide = mi.UInt32(guide.astype(np.uint32))
        self._last = dr.opaque(mi.UInt32, self.count - 1)
        self._scale = dr.opaque(mi.Float, self.bins)
        self._last_bin = dr.opaque(mi.Float, self.bins - 1)
        self.steps = int(np.diff(guide).max(initial=0)).bit_length()

    def search(self, u: mi.Float) -> mi.UInt32:
        """The first index i with ``cdf[i] > u`` (``count − 1`` if none) for u in [0, 1)."""
        u = mi.Float(u)
        bin_ = mi.UInt32(dr.clip(dr.floor(u * self._scale), 0, self._last_bin))
        low = dr.gather(mi.UInt32, self.guide, bin_)
        high = dr.gather(mi.UInt32, self.guide, bin_ + 1)
        return lower_bound(self.cdf, self._last, low, high, self.steps, u)


def lower_bound(cdf: mi.Float, last: mi.UInt32, low: mi.UInt32, high: mi.UInt32, steps: int,
                 u: mi.Float) -> mi.UInt32:
    """The first i in [low, high] with ``cdf[i] > u`` (``high`` if none), by binary lifting
    over ``steps`` halvings (``2**steps`` > high − low): the predicate cdf[i − 1] ≤ u is true
    up to the answer and false after it, so taking every step that keeps it lands there;
    ``last`` = the table's last index."""
    index = mi.UInt32(low)
    for step in reversed(range(steps)):
        probe = index + (1 << step)
        inside = probe <= high
        below = dr.gather(mi.Float, cdf, dr.minimum(probe - 1, last), inside) <= u
        index = dr.select(inside & below, probe, index)
    return dr.minimum(index, last)
