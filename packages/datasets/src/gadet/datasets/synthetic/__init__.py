"""The synthetic lidar world: spinning and solid-state lidars over continuous terrain, with
per-point truth.

Drives are written in the real KITTI formats (raw drives with tracklets, or the object layout),
so that everything downstream reads them through the code that reads real KITTI. See
:mod:`~gadet.datasets.synthetic.terrain`, :mod:`~gadet.datasets.synthetic.sensor`,
:mod:`~gadet.datasets.synthetic.sensors` (the sensor catalogue),
:mod:`~gadet.datasets.synthetic.rig` (several sensors on one car),
:mod:`~gadet.datasets.synthetic.scene`, :mod:`~gadet.datasets.synthetic.drive` and
:mod:`~gadet.datasets.synthetic.writers`; :mod:`~gadet.datasets.synthetic.style` holds the
opt-in world styles (``kitti``: a world that looks like KITTI to a detector) and their domain
randomisation.
"""

from gadet.datasets.synthetic.drive import TERRAIN_CHOICES, kitti_calib, simulate_drive
from gadet.datasets.synthetic.rig import Rig, load_rig, single_sensor_rig
from gadet.datasets.synthetic.sensor import Hdl64e, hdl64e
from gadet.datasets.synthetic.sensors import SENSORS, make_sensor
from gadet.datasets.synthetic.style import Randomisation, WorldStyle, kitti_style, make_style
from gadet.datasets.synthetic.terrain import Terrain, make_terrain

__all__ = [
    "SENSORS", "TERRAIN_CHOICES", "Hdl64e", "Randomisation", "Rig", "Terrain", "WorldStyle",
    "hdl64e", "kitti_calib", "kitti_style", "load_rig", "make_sensor", "make_style",
    "make_terrain", "simulate_drive", "single_sensor_rig",
]
