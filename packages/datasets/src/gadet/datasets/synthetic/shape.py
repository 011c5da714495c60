"""An object's shape: labelled primitives in the object's own frame.

The frame: x along the heading, y to the left, z up from the bottom (m). A shape's label box
is the tight box around the union of its primitives (grown by the scene's margin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Shape:
    """Primitives in an object's own frame: x along the heading, y left, z up from the bottom.

    Parameters
    ----------
    kind : ndarray of shape (Q,), int8
    center : ndarray of shape (Q, 3)
    half : ndarray of shape (Q, 3)
    reflectivity : ndarray of shape (Q,)
    semantic : ndarray of shape (Q,), uint32
    return_probability : ndarray of shape (Q,), optional
        Probability that a hit returns (glass: little); ``None`` is 1 everywhere.
    """

    kind: np.ndarray
    center: np.ndarray
    half: np.ndarray
    reflectivity: np.ndarray
    semantic: np.ndarray
    return_probability: np.ndarray | None = None

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Tight axis-aligned bounds ``(lo (3,), hi (3,))`` of the union, in the object frame."""
        return (self.center - self.half).min(0), (self.center + self.half).max(0)


def make_shape(parts: list[tuple], *, return_probability: list[float] | None = None) -> Shape:
    """A shape from ``(kind, centre (3,), half (3,), reflectivity, semantic)`` tuples."""
    kind, center, half, refl, sem = zip(*parts, strict=True)
    ret = None if return_probability is None else np.asarray(return_probability, np.float64)
    if ret is not None and len(ret) != len(kind):
        raise ValueError(f"return_probability has {len(ret)} entries for {len(kind)} parts")
    return Shape(
        kind=np.asarray(kind, np.int8), center=np.asarray(center, np.float64),
        half=np.asarray(half, np.float64), reflectivity=np.asarray(refl, np.float64),
        semantic=np.asarray(sem, np.uint32), return_probability=ret,
    )


__all__ = ["Shape", "make_shape"]
