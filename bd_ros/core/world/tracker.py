"""A microscope tracker: noisy, delayed, lossy pose measurements at a camera's frame rate.

Frame ``k`` is captured at simulated time ``k / rate_hz`` (a fixed grid, like the thermal
noise's) and published ``latency_s`` later. Each robot's measurement of frame ``k`` is the true
pose plus Gaussian errors (``position_noise_m`` per axis, ``heading_noise_rad``), or lost with
probability ``dropout``; the draws come from the tracker's stream of
:class:`~bd_ros.core.model.noise.GridNormals` (seeded like the noise, disjoint from it), so they are
a function of the seed, the robot and ``k`` only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.angles import wrap_angle
from ..model.noise import TRACKER_STREAM, GridNormals
from ..model.params import finite_number

__all__ = ['TrackerSettings', 'TrackedFrame', 'PoseTracker']


@dataclass(frozen=True)
class TrackerSettings:
    """The tracker's frame rate (0: off), errors, delay and loss probability."""

    rate_hz: float = 0.0
    position_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    latency_s: float = 0.0
    dropout: float = 0.0

    def __post_init__(self):
        for name in ('rate_hz', 'position_noise_m', 'heading_noise_rad', 'latency_s'):
            if finite_number(f'tracking {name}', getattr(self, name)) < 0:
                raise ValueError(f'tracking {name} must be >= 0, got {getattr(self, name)!r}')
        if not 0.0 <= finite_number('tracking dropout', self.dropout) <= 1.0:
            raise ValueError(f'tracking dropout must be in [0, 1], got {self.dropout!r}')

    @property
    def on(self) -> bool:
        return self.rate_hz > 0.0

    @property
    def covariance(self) -> tuple[float, ...]:
        """Row-major 6x6 covariance of ``(x, y, z, roll, pitch, yaw)`` of a measurement: the
        tracker's errors (the plane motion has no z, roll or pitch)."""
        c = [0.0] * 36
        c[0] = c[7] = self.position_noise_m ** 2
        c[35] = self.heading_noise_rad ** 2
        return tuple(c)


@dataclass(frozen=True)
class TrackedFrame:
    """One frame: capture index and time, the measured poses and which robots were seen.

    Attributes
    ----------
    index : int
    capture_time_s : float
        Simulated time of the capture (``index / rate_hz``).
    poses : ndarray, shape (n, 3)
        Measured ``(x_m, y_m, heading_rad)`` per robot (rows of lost robots are NaN).
    seen : ndarray of bool, shape (n,)
    """

    index: int
    capture_time_s: float
    poses: np.ndarray
    seen: np.ndarray


class PoseTracker:
    """Measurements of ``n`` robots by a tracker with ``settings``, seeded by ``seed``."""

    def __init__(self, settings: TrackerSettings, seed: int, n: int = 1):
        if not settings.on:
            raise ValueError('tracking rate_hz must be > 0 for a tracker')
        self.settings, self.n = settings, int(n)
        self._normals = GridNormals(seed, range(self.n), 4, TRACKER_STREAM)
        self.period_ns = 1e9 / settings.rate_hz

    def capture_ns(self, index: int) -> int:
        """Simulated time [ns] of frame ``index``."""
        return int(round(index * self.period_ns))

    def next_index(self, sim_ns: int) -> int:
        """The first frame captured at or after simulated time ``sim_ns``."""
        k = max(0, math.floor(sim_ns / self.period_ns))
        while self.capture_ns(k) < sim_ns:
            k += 1
        return k

    def capture(self, index: int, true_poses) -> TrackedFrame:
        """Frame ``index`` of robots at ``true_poses`` (shape ``(n, 3)``)."""
        from scipy.special import ndtr   # imported where used: scipy.special is slow to import
        s = self.settings
        z = self._normals.cell(index)
        poses = np.array(true_poses, dtype=float).reshape(self.n, 3)
        poses[:, 0] += s.position_noise_m * z[:, 0]
        poses[:, 1] += s.position_noise_m * z[:, 1]
        poses[:, 2] = wrap_angle(poses[:, 2] + s.heading_noise_rad * z[:, 2])
        seen = ndtr(z[:, 3]) >= s.dropout
        poses[~seen] = np.nan
        return TrackedFrame(index, self.capture_ns(index) / 1e9, poses, seen)
