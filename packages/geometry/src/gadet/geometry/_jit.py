"""Optional compiled kernels: numba when it is installed, the numpy code otherwise.

``gadet.geometry`` depends on numpy and scipy only. A few hot loops (the ground surface's binning
and min filter, the BEV features, the anchors' pruning table, GT sampling's global transforms)
are memory-bound chains of numpy passes; fused into compiled loops they run two to four times
faster. numba is therefore an optional extra (``pip install gadet-geometry[fast]``), and every
kernel written for it has a numpy twin that gives the same result bit for bit (the tests compare
the two: ``tests/geometry/test_jit.py`` for the surface, the module's own tests for the rest).

Set ``GADET_NUMBA=0`` in the environment to use the numpy code even where numba is installed.
Kernel modules (``_ground_kernels`` and the like) import numba at their top and are themselves
imported lazily, at the first call that uses them, so importing ``gadet.geometry`` stays cheap
and never needs numba. Compiled code is cached on disk (``cache=True``), so a new process (a
data-loader worker, a CI run) pays the compilation only once per machine.
"""

from __future__ import annotations

import functools
import importlib.util
import os

__all__ = ["numba_enabled"]


@functools.cache
def numba_enabled() -> bool:
    """Whether compiled kernels are used: numba is importable and ``GADET_NUMBA`` is not ``0``."""
    if os.environ.get("GADET_NUMBA", "1").strip() == "0":
        return False
    return importlib.util.find_spec("numba") is not None


def kernel_jit(**options):
    """``numba.njit`` for a kernel that only reads and writes the arrays it is given.

    Compiled with ``cache=True``, ``nogil=True`` and without numba's runtime (NRT, ``_nrt``):
    with it, every array view made in a loop (a row ``a[i]``, a slice ``a[k:]``) increfs and
    decrefs its buffer's reference count with an atomic instruction. The ground surface's min
    filter makes about fifteen views per row, and the atomics were a quarter of its time (0.90
    against 0.69 ms per KITTI sweep, the same surface bit for bit). Without the runtime a kernel
    cannot allocate, which numba refuses at compile time, so the kernels that make arrays keep
    plain ``numba.njit``. ``_nrt`` is one of numba's jit options (its maintainers use it in
    their reports); where a numba version no longer knows it, the kernel keeps the runtime.

    This function imports numba: only the kernel modules call it.
    """
    import numba
    from numba.core import cpu

    flags = {"cache": True, "nogil": True, **options}
    if hasattr(cpu.CPUTargetOptions, "_nrt"):
        flags["_nrt"] = False
    return numba.njit(**flags)
