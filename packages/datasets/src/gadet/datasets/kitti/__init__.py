"""KITTI readers and writers: object ``label_2`` / ``calib`` / velodyne / planes, raw drives and
tracklets, and the camera <-> lidar conversions (DESIGN.md, "Conventions").

Submodules: :mod:`.labels`, :mod:`.calib`, :mod:`.convert`, :mod:`.object`, :mod:`.raw`.
"""
