"""Training augmentation (paper, section 3.5): ground-aware GT sampling, then the global flip,
rotation and scale; optionally, before them, the object-part dropout of
:mod:`gadet.geometry.augment.parts`.

Start reading at :mod:`gadet.geometry.augment.gt_sampling`: its module docstring states the
paper's steps and :func:`~gadet.geometry.augment.gt_sampling.place_objects` is their numpy
definition, one object and one try at a time over the whole frame. The global transforms are in
:mod:`gadet.geometry.augment.transforms`. The private modules are the compiled path behind the
same functions (``_compiled``, with its kernels in ``gadet.geometry._kernels``), its spatial
index (``_scene_index``) and rng rewinding (``_rng``), the footprint samples (``_footprint``)
and the database's class index (``_database``).
"""

from gadet.geometry.augment._footprint import footprint_samples
from gadet.geometry.augment.gt_sampling import (
    DEFAULT_FOOTPRINT_STEP_M,
    DEFAULT_GROUND_TOLERANCE_M,
    DEFAULT_MAX_GROUND_RANGE_M,
    DEFAULT_OBJECTS_PER_SLOT,
    DEFAULT_TRIES_PER_OBJECT,
    FOOTPRINT_MARGIN_M,
    MAX_BOTTOM_SEARCH_M,
    MIN_GROUND_POINTS,
    GtSamplingSettings,
    PastedScene,
    SampledObjects,
    sample_ground_truth,
    sample_ground_truth_parts,
)
from gadet.geometry.augment.parts import PART_NAMES, PartParams, box_parts, drop_object_parts
from gadet.geometry.augment.transforms import (
    FlipParams,
    GlobalParams,
    RotationParams,
    ScaleParams,
    flip_rotate_scale,
    random_flip,
    random_rotation,
    random_scale,
)

__all__ = [
    "DEFAULT_FOOTPRINT_STEP_M",
    "DEFAULT_GROUND_TOLERANCE_M",
    "DEFAULT_MAX_GROUND_RANGE_M",
    "DEFAULT_OBJECTS_PER_SLOT",
    "DEFAULT_TRIES_PER_OBJECT",
    "FOOTPRINT_MARGIN_M",
    "MAX_BOTTOM_SEARCH_M",
    "MIN_GROUND_POINTS",
    "PART_NAMES",
    "FlipParams",
    "GlobalParams",
    "GtSamplingSettings",
    "PartParams",
    "PastedScene",
    "RotationParams",
    "SampledObjects",
    "ScaleParams",
    "box_parts",
    "drop_object_parts",
    "flip_rotate_scale",
    "footprint_samples",
    "random_flip",
    "random_rotation",
    "random_scale",
    "sample_ground_truth",
    "sample_ground_truth_parts",
]
