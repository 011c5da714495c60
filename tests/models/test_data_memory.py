"""retain_freed_memory: a frame's worth of freed arrays comes back on warm heap pages."""

import subprocess
import sys

from gadet.models.data import _memory
from gadet.models.data._memory import retain_freed_memory

# One "frame": six 4 MiB arrays made, touched and freed together, ten times, in a fresh process;
# prints the minor page faults per frame.
_FRAMES = """
import resource, runpy, sys
import numpy as np
if sys.argv[1] == "retain":  # the module alone, without importing torch through the package
    assert runpy.run_path(sys.argv[2])["retain_freed_memory"]()
def frame():
    arrays = [np.empty(1 << 20, np.float32) for _ in range(6)]
    for a in arrays:
        a.fill(1.0)
    return sum(float(a[-1]) for a in arrays)
frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
assert all(frame() == 6.0 for _ in range(10))
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


def _faults_per_frame(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", _FRAMES, mode, _memory.__file__],
                         capture_output=True, text=True, check=True)
    return float(out.stdout)


def test_freed_frame_arrays_come_back_without_page_faults():
    # glibc trims the 24 MiB freed at the heap's top, so each frame faults its pages in again
    # (6144 pages of 4 KiB); with the thresholds raised it reuses them
    assert _faults_per_frame("default") > 1000
    assert _faults_per_frame("retain") < 100


def test_retain_freed_memory_is_once_per_process():
    assert retain_freed_memory() is True
    assert retain_freed_memory() is True
