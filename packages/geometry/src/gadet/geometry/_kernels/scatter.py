"""The scatter of the ground surface's binning: each point's code into its cell's running max.

:func:`scatter_max` is ``hmap[cells[k]] = max(hmap[cells[k]], codes[k])`` for every ``k`` in
order, the update of ``gadet.geometry._kernels.ground.bin_max`` (``np.maximum.at`` of the numpy
path). A max is exact in any order, so the points can be taken in any order; this one takes
the quarters of a chunk as four interleaved streams. Successive points of a lidar scan often
fall in the same cell, and then each update reads the value that the one before has just
stored: in one stream those read-after-write chains follow each other, in four streams (four
stretches of the scan, mostly in different cells) the processor runs four chains at once.

This module imports numba (through :func:`gadet.geometry._kernels.kernel`).
"""

from __future__ import annotations

import numpy as np

from gadet.geometry._kernels import kernel

__all__ = ["STREAMS", "scatter_max"]

STREAMS = 4  # interleaved stretches of a chunk


@kernel(inline=True)
def _max_at(hmap, slot, code):
    """``hmap[slot] = max(hmap[slot], code)``, branch-free: successive points often share a
    cell, and a taken-or-not store would be mispredicted about half the time."""
    h = hmap[slot]
    hmap[slot] = code if code > h else h


@kernel
def scatter_max(cells, codes, hmap, m):
    """``hmap[cells[k]] = max(hmap[cells[k]], codes[k])`` for ``k < m``.

    Parameters
    ----------
    cells : ndarray of shape (>= m,), int32
        Each point's slot in ``hmap`` (``>= 0``).
    codes : ndarray of shape (>= m,), int16
        Each point's height code.
    hmap : ndarray of int16
        The height map; updated in place.
    m : int
        Points.
    """
    s = m // STREAMS
    c1, c2, c3 = cells[s:], cells[2 * s :], cells[3 * s :]
    d1, d2, d3 = codes[s:], codes[2 * s :], codes[3 * s :]
    for k in range(s):
        # unsigned slots: numba's wrap-around of negative indices costs about 15 % of the loop
        _max_at(hmap, np.uint64(cells[k]), codes[k])
        _max_at(hmap, np.uint64(c1[k]), d1[k])
        _max_at(hmap, np.uint64(c2[k]), d2[k])
        _max_at(hmap, np.uint64(c3[k]), d3[k])
    for k in range(STREAMS * s, m):
        _max_at(hmap, np.uint64(cells[k]), codes[k])
    return 0
