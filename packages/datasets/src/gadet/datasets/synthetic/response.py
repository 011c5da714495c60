"""How a lidar turns hits into returns: dropout, range noise and intensity.

The first model of :func:`gadet.datasets.synthetic.sensor.noisy_returns` stays the default.
A :class:`SensorResponse` on a sensor replaces it with a model shaped after KITTI's HDL-64E:

- a return is lost with probability ``dropout + range_dropout (t / t_max)^2
  + dark_dropout max(0, 1 - r / dark_reflectivity) + grazing_dropout max(0, 1 - cos /
  grazing_cos)`` (``t`` slant range, ``r`` the surface's reflectivity, ``cos`` the
  incidence cosine), then kept only with the hit's own return probability (glass returns little);
- the range gets Gaussian noise of ``range_noise_m``;
- the intensity is ``scale * r * ((1 - w) + w cos) / (1 + (t / range_knee_m)^4)``, times a
  log-normal surface texture (``exp(N(0, intensity_texture))``: wear, markings, dirt) plus noise,
  clipped to [0, 0.99], read as 0 below ``intensity_floor`` (the receiver's threshold) and
  rounded down to ``intensity_step`` (KITTI stores hundredths), so
  dark paint and glass read near 0 as they do in the real sweeps (about 4 in 10 of the points
  on real KITTI cars have an intensity below 0.01), and so does most of what lies beyond 50 m
  (on the real sweeps, 7 in 10 points beyond 40 m: the response falls steeply there).

Shapes: ``H`` hits, ``N`` kept points. Lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorResponse:
    """Dropout, noise and intensity parameters (see the module docstring for the model).

    Parameters
    ----------
    dropout : float
        Base probability that a return is lost.
    range_dropout : float
        Added at the maximum range, growing with the squared range fraction.
    dark_dropout, dark_reflectivity : float
        Added on a surface of reflectivity 0, falling to 0 at ``dark_reflectivity``.
    grazing_dropout, grazing_cos : float
        Added at grazing incidence, falling to 0 at an incidence cosine of ``grazing_cos``.
    range_noise_m : float
        Standard deviation of the range noise (m).
    intensity_scale : float
        Multiplies every intensity (a rig's gain).
    incidence_weight : float
        ``w`` in [0, 1]: how much the intensity follows the incidence cosine.
    range_knee_m : float
        The intensity falls as ``1 / (1 + (t / range_knee_m)^4)``: half at this range.
    intensity_texture : float
        Standard deviation of the log of the multiplicative surface texture.
    intensity_noise : float
        Standard deviation of the additive intensity noise.
    intensity_floor : float
        Intensities below it read 0.
    intensity_step : float
        Intensities are rounded down to a multiple of it (0: no rounding).
    """

    dropout: float = 0.02
    range_dropout: float = 0.25
    dark_dropout: float = 0.3
    dark_reflectivity: float = 0.1
    grazing_dropout: float = 0.6
    grazing_cos: float = 0.2
    range_noise_m: float = 0.02
    intensity_scale: float = 1.0
    incidence_weight: float = 0.6
    range_knee_m: float = 35.0
    intensity_texture: float = 0.3
    intensity_noise: float = 0.015
    intensity_floor: float = 0.03
    intensity_step: float = 0.01

    def __post_init__(self) -> None:
        for name in ("dropout", "range_dropout", "dark_dropout", "grazing_dropout",
                     "incidence_weight"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"SensorResponse.{name} must be in [0, 1], got {v}")
        for name in ("dark_reflectivity", "grazing_cos", "range_knee_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SensorResponse.{name} must be > 0, got {getattr(self, name)}")
        for name in ("range_noise_m", "intensity_scale", "intensity_texture", "intensity_noise",
                     "intensity_floor", "intensity_step"):
            if getattr(self, name) < 0:
                raise ValueError(f"SensorResponse.{name} must be >= 0, got {getattr(self, name)}")


def keep_probability(response: SensorResponse, t: np.ndarray, max_range_m: float,
                     refl: np.ndarray, cos_inc: np.ndarray,
                     return_p: np.ndarray | None = None) -> np.ndarray:
    """Probability that each hit returns, shape (H,), in [0, 1]."""
    r_frac = t / max_range_m
    lost = (response.dropout + response.range_dropout * r_frac**2
            + response.dark_dropout * np.clip(1.0 - refl / response.dark_reflectivity, 0.0, 1.0)
            + response.grazing_dropout * np.clip(1.0 - cos_inc / response.grazing_cos, 0.0, 1.0))
    keep_p = 1.0 - np.clip(lost, 0.0, 1.0)
    return keep_p if return_p is None else keep_p * np.asarray(return_p, np.float64)


def intensity(response: SensorResponse, t: np.ndarray, refl: np.ndarray,
              cos_inc: np.ndarray) -> np.ndarray:
    """Noise-free intensity of each hit, shape (H,), before clipping and rounding."""
    w = response.incidence_weight
    return (response.intensity_scale * refl * ((1.0 - w) + w * cos_inc)
            / (1.0 + (t / response.range_knee_m) ** 4))


def respond(
    response: SensorResponse, sensor, d_sensor: np.ndarray, t: np.ndarray, refl: np.ndarray,
    cos_inc: np.ndarray, rng: np.random.Generator, *, return_p: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The kept points (N, 4) float32 ``[x, y, z, intensity]`` in the sensor frame, and the
    keep mask (H,); ``sensor`` supplies ``max_range_m``, ``d_sensor`` (H, 3) the unit rays."""
    keep = rng.random(len(t)) < keep_probability(response, t, sensor.max_range_m, refl,
                                                   cos_inc, return_p)
    t_noisy = t + rng.normal(0.0, response.range_noise_m, len(t))
    texture = np.exp(rng.normal(0.0, response.intensity_texture, len(t)))
    value = (intensity(response, t, refl, cos_inc) * texture
             + rng.normal(0.0, response.intensity_noise, len(t)))
    value = np.clip(value, 0.0, 0.99)
    value = np.where(value < response.intensity_floor, 0.0, value)
    if response.intensity_step > 0:
        value = np.floor(value / response.intensity_step + 1e-9) * response.intensity_step
    xyz = d_sensor * t_noisy[:, None]
    points = np.concatenate([xyz, value[:, None]], axis=1)[keep].astype(np.float32)
    return points, keep


__all__ = ["SensorResponse", "intensity", "keep_probability", "respond"]
