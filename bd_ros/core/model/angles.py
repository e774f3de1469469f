"""Angles and planar orientations: one convention for the whole package.

Headings, courses and yaws are radians, counter-clockwise from +x (REP 103). Wrapped angles lie
in ``(-pi, pi]``, the interval ROS's ``angles::normalize_angle`` uses. A planar orientation as a
quaternion is a rotation about +z; the yaw of any quaternion is its ZYX-Euler yaw (roll and pitch
dropped), computed without assuming unit length.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['wrap_angle', 'angle_difference', 'yaw_from_quaternion', 'quaternion_from_yaw']


def wrap_angle(a):
    """``a`` wrapped to ``(-pi, pi]``; a float for a scalar, an array for an array."""
    if isinstance(a, (float, int)):
        # The same arithmetic on a Python float (the controllers wrap scalars at every update,
        # where numpy's cost per call is most of the time).
        w = a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))
        return float(w + 2.0 * math.pi if w <= -math.pi else min(w, math.pi))
    w = np.asarray(a, dtype=float)
    w = w - 2.0 * np.pi * np.ceil((w - np.pi) / (2.0 * np.pi))
    # Rounding can leave -pi (or a hair below), or a hair above pi, for inputs at odd
    # multiples of pi.
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, np.minimum(w, np.pi))
    return float(w) if w.ndim == 0 else w


def angle_difference(a, b):
    """``a - b`` wrapped to ``(-pi, pi]``: the signed turn from ``b`` to ``a``."""
    return wrap_angle(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw in ``(-pi, pi]`` of the quaternion ``(x, y, z, w)``, any non-zero length.

    Raises ``ValueError`` for a non-finite component or the zero quaternion.
    """
    comps = (x, y, z, w)
    if not all(math.isfinite(c) for c in comps):
        raise ValueError(f'orientation has non-finite components {comps}')
    if x == y == z == w == 0.0:
        raise ValueError('orientation is the zero quaternion')
    # ZYX Euler yaw; both arguments scale with the squared length, so no normalisation is
    # needed.
    return wrap_angle(math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation by ``yaw`` about +z."""
    h = 0.5 * yaw
    return 0.0, 0.0, math.sin(h), math.cos(h)
