"""View directions on a bundle's panorama: yaw and pitch <-> panorama pixels.

The yaw convention shared by the hot spots, the tours and the viewer (docs/tours.md):

* a wrapping (360°) panorama: ``yaw_deg = 360 * x / width`` (x = 0 is yaw 0, increasing
  to the right), taken modulo 360;
* a partial panorama: ``yaw_deg = degrees(x / focal_px)``, the cylinder's own angle from
  its left edge.

Pitch (positive up) follows the cylinder: ``y = horizon_row - focal_px * tan(pitch)``.
For a partial panorama (its image is the conic mosaic) this is the frame-0 approximation.
Pixel coordinates are (x, y) with the origin at the centre of the top-left pixel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np


def _pano(panorama: Mapping) -> tuple[int, int, bool, float, float]:
    return (
        int(panorama["width"]),
        int(panorama["height"]),
        bool(panorama["wraps"]),
        float(panorama["focal_px"]),
        float(panorama["horizon_row"]),
    )


def wrap_deg(a):
    """Angles in degrees brought into ``[0, 360)`` (scalar or array)."""
    out = np.mod(a, 360.0)
    # np.mod(-1e-17, 360) is 360.0 in floating point
    out = np.where(out >= 360.0, 0.0, out)
    return float(out) if np.ndim(out) == 0 else out


def signed_deg(a):
    """Angles in degrees brought into ``[-180, 180)`` (scalar or array)."""
    out = np.mod(np.asarray(a, dtype=np.float64) + 180.0, 360.0) - 180.0
    return float(out) if np.ndim(out) == 0 else out


def x_to_yaw(panorama: Mapping, x):
    """Panorama column(s) ``x`` -> yaw in degrees (see the module docstring).

    Parameters
    ----------
    panorama : mapping
        ``manifest["panorama"]`` (``width``, ``height``, ``wraps``, ``focal_px``,
        ``horizon_row``).
    x : float or ndarray
        Panorama x, pixels.
    """
    width, _, wraps, focal, _ = _pano(panorama)
    x = np.asarray(x, dtype=np.float64)
    yaw = wrap_deg(360.0 * x / width) if wraps else np.degrees(x / focal)
    return float(yaw) if np.ndim(yaw) == 0 else yaw


def yaw_to_x(panorama: Mapping, yaw):
    """Yaw in degrees -> panorama column (the inverse of :func:`x_to_yaw`).

    A wrapping panorama takes the yaw modulo 360; a partial one may give an x outside the
    image (the caller checks).
    """
    width, _, wraps, focal, _ = _pano(panorama)
    yaw = np.asarray(yaw, dtype=np.float64)
    x = wrap_deg(yaw) / 360.0 * width if wraps else np.radians(yaw) * focal
    return float(x) if np.ndim(x) == 0 else x


def y_to_pitch(panorama: Mapping, y):
    """Panorama row(s) ``y`` -> pitch in degrees, positive up."""
    _, _, _, focal, horizon = _pano(panorama)
    p = np.degrees(np.arctan((horizon - np.asarray(y, dtype=np.float64)) / focal))
    return float(p) if np.ndim(p) == 0 else p


def pitch_to_y(panorama: Mapping, pitch):
    """Pitch in degrees (positive up, within +-90) -> panorama row."""
    _, _, _, focal, horizon = _pano(panorama)
    y = horizon - focal * np.tan(np.radians(np.asarray(pitch, dtype=np.float64)))
    return float(y) if np.ndim(y) == 0 else y


def span_deg(panorama: Mapping) -> float:
    """The yaw range the panorama covers: 360, or ``degrees(width / focal_px)``."""
    width, _, wraps, focal, _ = _pano(panorama)
    return 360.0 if wraps else math.degrees(width / focal)
