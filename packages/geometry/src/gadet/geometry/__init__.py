"""Ground-aware lidar geometry, numpy and scipy only.

Conventions (``../shared/DESIGN.md``, "Conventions"):

- Lidar frame: x forward, y left, z up, metres, origin at the sensor.
- Points: float32 ``(N, 4)`` ``[x, y, z, intensity]``; an empty frame is ``(0, 4)``.
- Boxes: float ``(M, 7)`` ``[x, y, z, l, w, h, yaw]``; ``(x, y, z)`` is the box centre, ``l``
  runs along the heading, ``w`` across it, ``h`` along z; ``yaw`` turns counter-clockwise about
  +z from +x, in radians, wrapped to ``[-pi, pi)``.

This package never imports torch.
"""

from gadet.geometry.grid import BevGrid

__all__ = ["BevGrid"]
