"""Measured poses and their trend fits: the heading controller's measurements.

:class:`PoseBuffer` keeps the recent poses (yaw unwrapped); :func:`wobble_fit` and
:func:`position_fit` fit their mean trend over a window by least squares on ``1, t`` and the
first two harmonics of the forcing frequency, so that the full model's fast wobble is fitted
out whatever the sample times (docs/model.md, sec. 7, measurements; docs/noise.md, sec. 6).
"""
from __future__ import annotations

import math

import numpy as np

from ..model.angles import angle_difference

__all__ = ['PoseBuffer', 'trend_design', 'wobble_fit', 'position_fit', 'wobble_resolved',
           'WOBBLE_MIN_SAMPLES', 'WOBBLE_PHASE_SPREAD', 'WOBBLE_RCOND']

#: Samples needed before the wobble harmonics are fitted, and the largest resultant length of
#: the sample phases (1: all in step) at which a harmonic is still fitted.
WOBBLE_MIN_SAMPLES = 10
WOBBLE_PHASE_SPREAD = 0.7
#: Singular values of the wobble fit below this fraction of the largest are dropped.
WOBBLE_RCOND = 1e-9


class PoseBuffer:
    """Recent poses ``(t, x, y, yaw)`` as rows of an array, for window fits; the yaw is
    unwrapped as poses come in (:meth:`add`). ``version`` changes with every change of the
    rows, so that what is computed from them can be kept until it does. The windows it
    returns are views of its array, valid until the next pose."""

    _MIN_CAPACITY = 256

    def __init__(self, horizon_s: float):
        self.horizon = horizon_s
        self.version = 0
        self.clear()

    def clear(self):
        self._a = np.empty((self._MIN_CAPACITY, 4))
        self._n = 0                 # rows stored; those from ``head`` on are within the horizon
        self.head = 0
        self.last_yaw: float | None = None
        self.version += 1

    def __len__(self):
        return self._n - self.head

    def add(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        """A measured pose at time ``t_s``, its yaw unwrapped against the last one;
        non-finite ones are dropped, and a time earlier than the last (replay, reset) starts
        the buffer afresh."""
        if not all(math.isfinite(v) for v in (t_s, x_m, y_m, yaw_rad)):
            return
        if len(self) and t_s < self.last[0]:
            self.clear()
        if self.last_yaw is not None:
            yaw_rad = self.last_yaw + angle_difference(yaw_rad, self.last_yaw)
        self.last_yaw = yaw_rad
        self.append(t_s, x_m, y_m, yaw_rad)

    def append(self, t, x, y, yaw):
        if self._n == len(self._a):     # full: keep the rows within the horizon, room for more
            keep = self._a[self.head:self._n]
            a = np.empty((max(self._MIN_CAPACITY, 2 * len(keep)), 4))
            a[:len(keep)] = keep
            self._a, self._n, self.head = a, len(keep), 0
        self._a[self._n] = (t, x, y, yaw)
        self._n += 1
        self.version += 1
        times = self._a[:, 0]
        while self.head < self._n and times[self.head] < t - self.horizon:
            self.head += 1

    @property
    def last(self) -> tuple[float, float, float, float]:
        return tuple(self._a[self._n - 1].tolist())

    def times(self, n: int) -> np.ndarray:
        """The times of the last ``n`` rows (fewer if there are not so many)."""
        return self._a[max(self.head, self._n - n):self._n, 0]

    def last_rows(self, n: int) -> np.ndarray:
        """The last ``n`` rows (fewer if there are not so many), shape ``(m, 4)``."""
        return self._a[max(self.head, self._n - n):self._n]

    def rows_since(self, t_start: float, max_rows: int | None = None) -> np.ndarray:
        """Rows from ``t_start`` on; evenly thinned to at most about ``2 max_rows`` (ending
        with the last) when ``max_rows`` is given."""
        lo = self.head + int(np.searchsorted(self._a[self.head:self._n, 0], t_start, 'left'))
        n = self._n - lo
        stride = max(1, n // max_rows) if max_rows else 1
        return self._a[self._n - 1 - (n - 1) // stride * stride:self._n:stride]


def trend_design(t: np.ndarray, t_ref: float, omega: float) -> np.ndarray:
    """Columns of a trend fit at sample times ``t``: ``1``, ``t - t_ref`` and, with enough
    samples whose phases spread over the forcing period, the first two harmonics of
    ``omega`` (see :func:`wobble_fit`)."""
    cols = [np.ones(len(t)), t - t_ref]
    if len(t) >= WOBBLE_MIN_SAMPLES:
        for j in (1, 2):
            ph = np.exp(1j * j * omega * t)
            if abs(ph.mean()) < WOBBLE_PHASE_SPREAD:
                cols += [ph.real, ph.imag]
    return np.column_stack(cols)


def wobble_fit(t: np.ndarray, values: np.ndarray, omega: float, t_eval: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean trend of ``values`` (shape ``(m, k)``) sampled at times ``t``: least squares on
    ``1, t`` and the first two harmonics of the forcing frequency ``omega``, so that the full
    model's fast wobble is fitted out whatever the sample times. Returns the trend's value at
    ``t_eval`` and its slope (each shape ``(k,)``), or ``None`` with fewer than two samples.

    When the sample phases do not spread over the forcing period (poses in step with it) the
    wobble cannot be told from the mean and the harmonics are left out.
    """
    m = len(t)
    if m < 2 or t[-1] - t[0] <= 0:
        return None
    A = trend_design(t, t_eval, omega)
    # Sample times in a short cycle of the forcing phase (e.g. 30 Hz poses of a 20 Hz forcing)
    # alias the second harmonic onto the first: their columns are dependent up to the
    # rounding of the stamps, and that direction must be dropped, not fitted.
    coef, *_ = np.linalg.lstsq(A, values, rcond=WOBBLE_RCOND)
    return coef[0], coef[1]


def position_fit(t: np.ndarray, xy: np.ndarray, omega: float
                  ) -> tuple[float, float, float] | None:
    """Filtered position: the trend of the positions ``xy`` (shape ``(m, 2)``) sampled at
    times ``t``, fitted as in :func:`wobble_fit`, at the last sample. Returns ``(x, y, se)``
    with ``se`` the standard error of each coordinate there, from the fit's residuals (0 when
    there are too few samples to tell), or ``None`` with fewer than two samples."""
    m = len(t)
    if m < 2 or t[-1] - t[0] <= 0:
        return None
    A = trend_design(t, t[-1], omega)
    coef, _, rank, _ = np.linalg.lstsq(A, xy, rcond=WOBBLE_RCOND)
    se = 0.0
    if m > rank + 1:
        resid = xy - A @ coef
        var = float((resid ** 2).sum()) / (2 * (m - rank))     # per coordinate
        # Variance of the intercept (the value at the last sample): var (A^T A)^+_00.
        se = math.sqrt(max(var * float(np.linalg.pinv(A.T @ A, rcond=WOBBLE_RCOND)[0, 0]),
                           0.0))
    return float(coef[0, 0]), float(coef[0, 1]), se


def wobble_resolved(t: np.ndarray, omega: float) -> bool:
    """Whether the sample times ``t`` have phases of the forcing frequency ``omega`` spread
    enough over its period (resultant length under WOBBLE_PHASE_SPREAD) for the harmonics to
    be told from the mean."""
    return abs(np.exp(1j * omega * t).mean()) < WOBBLE_PHASE_SPREAD
