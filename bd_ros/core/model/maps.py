"""The averaged model evaluated over many robots and forcings at once (numpy arrays).

:class:`~bd_ros.core.model.averaged.MeanRates` serves one robot and forcing; a parameter map asks the
same questions of thousands. Here every quantity carries a leading axis of points:

1. :func:`mean_rate_coefficients` gives, per point, the coefficients ``[c0, a1, b1, a2, b2]``
   of ``dphi/dt`` and of the drift velocity along ``sigma`` as trigonometric polynomials of
   degree <= 2 in the heading (physics.md section 3), from 8 samples per turn, as
   :class:`MeanRates` does;
2. :func:`rectilinear_map` finds every rectilinear state (``dphi/dt = 0``) per point the way
   :meth:`MeanRates.rectilinear_states` does (sign changes on the same 721-point grid, a
   double root where a sampled minimum of ``|dphi/dt|`` vanishes), the roots refined by
   bisection instead of Brent's method, and reports the regime and the stable state whose
   heading lies in ``[0, pi)``.

Each point's result depends on that point's inputs only (every operation is elementwise along
the points axis), so a map computed in pieces equals the map computed at once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._kernels import trig_py
from .angles import wrap_angle
from .params import Dimensionless
from .averaged import REGIMES, ROOT_ZERO_ULPS, RateTable

__all__ = ['GroupArrays', 'mean_rate_coefficients', 'trig_eval', 'trig_slope',
           'rectilinear_map', 'RectilinearMap', 'REGIMES']

_SAMPLES = 8            # samples per turn: exact for trigonometric degree <= 3
_GRID = 721             # root bracketing grid over [-pi, pi], as MeanRates uses
_BISECTIONS = 60        # halvings of a grid cell (2 pi / 720): far below 1e-15 rad
_SAME_ROOT = 1e-9       # roots closer than this (rad) are one root, as in MeanRates


@dataclass(frozen=True)
class GroupArrays:
    """The paper's dimensionless groups of ``n`` robots (physics.md section 1), as arrays.

    Attributes
    ----------
    spring : ndarray of bool, shape (n,)
        True for a spring robot, False for a rod.
    R1, R2, delta, eps, alpha, k : ndarray of float, shape (n,)
        As in :class:`~bd_ros.core.model.params.Dimensionless` (already validated there).
    """

    spring: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    delta: np.ndarray
    eps: np.ndarray
    alpha: np.ndarray
    k: np.ndarray

    @classmethod
    def from_params(cls, params: list[Dimensionless]) -> 'GroupArrays':
        """Stack validated :class:`Dimensionless` robots."""
        col = {name: np.array([getattr(p, name) for p in params], dtype=float)
               for name in ('R1', 'R2', 'delta', 'eps', 'alpha', 'k')}
        return cls(spring=np.array([p.robot_type == 'spring' for p in params], dtype=bool),
                   **col)

    def take(self, index) -> 'GroupArrays':
        """The robots at ``index`` (an index array), in that order."""
        return GroupArrays(**{name: getattr(self, name)[index] for name in
                              ('spring', 'R1', 'R2', 'delta', 'eps', 'alpha', 'k')})

    # Derived groups, the formulas of Dimensionless (physics.md sections 1 and 3).
    @property
    def kappa(self) -> np.ndarray:
        return self.R1 * self.R2

    @property
    def gamma(self) -> np.ndarray:
        return 2.0 * self.alpha / self.kappa

    @property
    def mu(self) -> np.ndarray:
        return self.delta * self.alpha * (self.R1 - self.R2)

    @property
    def K(self) -> np.ndarray:
        return 2.0 * self.k / self.kappa


def _projection() -> np.ndarray:
    """Rows projecting 8 equally spaced samples onto 1, cos, sin, cos 2, sin 2 (the real DFT)."""
    t = 2 * np.pi * np.arange(_SAMPLES) / _SAMPLES
    n = _SAMPLES
    return np.vstack([np.full(n, 1.0 / n), (2.0 / n) * np.cos(t), (2.0 / n) * np.sin(t),
                      (2.0 / n) * np.cos(2 * t), (2.0 / n) * np.sin(2 * t)])


_PROJECTION = _projection()
_SAMPLE_PHI = 2 * np.pi * np.arange(_SAMPLES) / _SAMPLES


def _coefficients(samples: np.ndarray) -> np.ndarray:
    """``(n, 5)`` coefficients of ``(n, 8)`` samples (round-off is zeroed by the caller's
    :class:`~bd_ros.core.model.averaged.RateTable`)."""
    # An explicit sum in a fixed order (no BLAS): the same result whatever n is.
    c = np.zeros((samples.shape[0], 5))
    for j in range(_SAMPLES):
        c += samples[:, j, None] * _PROJECTION[:, j]
    return c


def mean_rate_coefficients(g: GroupArrays, orders, gx, gy, lt, variant: str = 'averaged'
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of the mean rotation rate and of the drift speed along ``sigma``.

    Parameters
    ----------
    g : GroupArrays
        ``n`` robots.
    orders : array_like of int, shape (m,)
        Harmonic orders ``j >= 1`` shared by all points (see :class:`~bd_ros.core.model.forcing.
        Forcing`).
    gx, gy, lt : array_like of complex, shape (n, m)
        Per point, the harmonics of ``g_x``, ``g_y`` and of the rod shape ``lt`` (ignored for
        spring robots). The elliptic forcing is order 1 with ``gx = i a``, ``gy = b``,
        ``lt = -i``.
    variant : {'averaged', 'printed'}
        Corrected model or the paper's printed one (physics.md section 3).

    Returns
    -------
    w, v : ndarray, shape (n, 5)
        ``dphi/dt = w0 + w1 cos phi + w2 sin phi + w3 cos 2phi + w4 sin 2phi`` and likewise the
        velocity component along ``sigma = (-sin phi, cos phi)``, in the paper's units.
    """
    if variant not in ('averaged', 'printed'):
        raise ValueError(f"variant must be 'averaged' or 'printed', got {variant!r}")
    orders = np.asarray(orders, dtype=float)
    gx, gy, lt = (np.asarray(x, dtype=complex) for x in (gx, gy, lt))
    gamma, mu, K = g.gamma[:, None], g.mu[:, None], g.K[:, None]
    # G = <g1^tau g2> (eq. oper-7): same-order harmonics average to Re(A conj B)/2.
    G = 0.5 * np.sum((gx / (1j * orders) * np.conj(gy)).real, axis=-1)[:, None]
    phi = _SAMPLE_PHI[None, :, None]                    # (1, 8, 1)
    cs, sn = np.cos(phi), np.sin(phi)
    # Spring: lt_j = -gamma (gx_j cos phi + gy_j sin phi) / (i j + K) (eq. eqn-l-A).
    gn = gx[:, None, :] * cs + gy[:, None, :] * sn
    lt_spring = -gamma[:, :, None] * gn / (1j * orders + K[:, :, None])
    lt_all = np.where(g.spring[:, None, None], lt_spring, lt[:, None, :])
    G1 = 0.5 * np.sum((lt_all * np.conj(gx[:, None, :])).real, axis=-1)
    G2 = 0.5 * np.sum((lt_all * np.conj(gy[:, None, :])).real, axis=-1)
    U = -G1 * sn[..., 0] + G2 * cs[..., 0]                # (n, 8)
    e2 = g.eps[:, None] ** 2
    if variant == 'averaged':
        dphi = e2 * gamma * (U + gamma * G)                 # physics.md sec. 3 (corrected)
        v_sigma = -0.5 * e2 * mu * (3 * U + gamma * G)
    else:
        dphi = e2 * gamma * (U - gamma * G)                 # eq. X-phi-final, as printed
        v_sigma = -e2 * mu * U
    table = RateTable(_coefficients(dphi), _coefficients(v_sigma))   # the one form
    return table.W, table.V


def trig_eval(c: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """``c0 + c1 cos + c2 sin + c3 cos 2 + c4 sin 2`` at ``phi``; ``c`` is ``(n, 5)``, ``phi``
    is ``(n,)`` or ``(n, q)`` (:func:`~bd_ros.core.model._kernels.trig`)."""
    c = c if phi.ndim == 1 else c[:, None, :]
    return trig_py(*np.moveaxis(c, -1, 0), np.cos(phi), np.sin(phi))


def trig_slope(c: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Derivative in ``phi`` of :func:`trig_eval` (``phi`` of shape ``(n,)``)."""
    return (-c[:, 1] * np.sin(phi) + c[:, 2] * np.cos(phi) - 2 * c[:, 3] * np.sin(2 * phi)
            + 2 * c[:, 4] * np.cos(2 * phi))


def _trig_on(c: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """:func:`trig_eval` of every point at the same headings ``phi`` (shape ``(q,)``), as one
    matrix product ``(n, 5) @ (5, q)``. Used only to bracket roots: a value within rounding
    of zero may land on either side, and the bracketed root is the same either way."""
    cs, sn = np.cos(phi), np.sin(phi)
    return c @ np.vstack([np.ones_like(phi), cs, sn, cs * cs - sn * sn, 2 * sn * cs])


@dataclass(frozen=True)
class RectilinearMap:
    """Regime and stable rectilinear state of each point (the paper's units).

    Attributes
    ----------
    regime : ndarray of int, shape (n,)
        Index into :data:`REGIMES`: straight (a stable rectilinear state exists), rotating or
        still (no mean motion at all).
    heading : ndarray, shape (n,)
        Heading of the stable state with heading in ``[0, pi)`` (a spring robot's stable
        states come in pairs ``phi0``, ``phi0 + pi``), or of the stable state folded into
        ``[0, pi)`` where it has no such copy (a rod); NaN unless straight.
    course : ndarray, shape (n,)
        Direction of travel ``atan2(vy, vx)`` of that state (perpendicular to ``heading``);
        NaN unless straight.
    speed : ndarray, shape (n,)
        Its speed; 0 when still, NaN when rotating.
    time_constant : ndarray, shape (n,)
        ``1/|d(dphi/dt)/dphi|`` there; NaN unless straight.
    n_states : ndarray of int, shape (n,)
        Number of rectilinear states in ``(-pi, pi]``, stable or not.
    """

    regime: np.ndarray
    heading: np.ndarray
    course: np.ndarray
    speed: np.ndarray
    time_constant: np.ndarray
    n_states: np.ndarray

    @property
    def regime_names(self) -> np.ndarray:
        return np.asarray(REGIMES, dtype=object)[self.regime]


def _roots(w: np.ndarray):
    """Every zero of ``dphi/dt`` per point: (point index, heading in (-pi, pi]) pairs."""
    grid = np.linspace(-np.pi, np.pi, _GRID)
    vals = _trig_on(w, grid)
    fa, fb = vals[:, :-1], vals[:, 1:]
    scale = np.abs(w).max(axis=1)
    # Samples within rounding of zero are roots, as in MeanRates.rectilinear_states.
    exact = np.abs(fa) <= (ROOT_ZERO_ULPS * np.finfo(float).eps) * scale[:, None]
    change = (fa * fb < 0) & ~exact
    # A tangency (double root) between samples counts only where no root precedes it, as in
    # MeanRates.rectilinear_states.
    mid = 0.5 * (grid[:-1] + grid[1:])
    tangent = (~exact & ~change
               & (np.abs(_trig_on(w, mid))
                  < 1e-12 * scale[:, None]))
    found = exact | change
    first_found = np.where(found.any(axis=1), found.argmax(axis=1), _GRID)
    first_tangent = np.where(tangent.any(axis=1), tangent.argmax(axis=1), _GRID)
    take_tangent = first_tangent < first_found
    pts, cells = np.nonzero(change)
    lo, hi = grid[cells], grid[cells + 1]
    flo = fa[pts, cells]
    c = w[pts]
    for _ in range(_BISECTIONS):
        m = 0.5 * (lo + hi)
        fm = trig_eval(c, m)
        left = (flo * fm) <= 0          # the sign change is in [lo, m]
        hi = np.where(left, m, hi)
        lo = np.where(left, lo, m)
        flo = np.where(left, flo, fm)
    roots = np.where(trig_eval(c, lo) == 0.0, lo, 0.5 * (lo + hi))
    ep, ec = np.nonzero(exact)
    tp = np.nonzero(take_tangent)[0]
    all_pts = np.concatenate([pts, ep, tp])
    all_phi = np.concatenate([roots, grid[ec], mid[first_tangent[tp]]])
    has_turn = np.any(w[:, 1:] != 0, axis=1)    # else no heading is singled out
    keep = has_turn[all_pts]
    return all_pts[keep], wrap_angle(all_phi[keep])


def rectilinear_map(w: np.ndarray, v: np.ndarray) -> RectilinearMap:
    """Regime and stable state per point from the coefficients of
    :func:`mean_rate_coefficients`."""
    n = w.shape[0]
    pts, phi = _roots(w)
    # One root per point and heading (a root found twice, e.g. at +-pi, counts once).
    order = np.lexsort((phi, pts))
    pts, phi = pts[order], phi[order]
    dup = np.zeros(pts.size, dtype=bool)
    if pts.size > 1:
        same_pt = pts[1:] == pts[:-1]
        dup[1:] = same_pt & (np.abs(wrap_angle(phi[1:] - phi[:-1])) < _SAME_ROOT)
        # The first and last roots of a point may be the same heading across +-pi.
        first = np.r_[True, ~same_pt]
        last = np.r_[~same_pt, True]
        fi, li = np.nonzero(first)[0], np.nonzero(last)[0]
        wrap_dup = (li > fi) & (np.abs(wrap_angle(phi[li] - phi[fi])) < _SAME_ROOT)
        dup[li[wrap_dup]] = True
    pts, phi = pts[~dup], phi[~dup]
    slope = trig_slope(w[pts], phi)
    stable = slope < 0
    n_states = np.bincount(pts, minlength=n)
    still = ~(np.any(w != 0, axis=1) | np.any(v != 0, axis=1))
    # The stable state reported: heading in [0, pi) first, else the first stable one.
    sp, sphi, sslope = pts[stable], phi[stable], slope[stable]
    in_half = (sphi >= 0) & (sphi < np.pi)
    rank = np.lexsort((sphi, ~in_half, sp))       # per point: in-half first, then by heading
    sp, sphi, sslope, in_half = sp[rank], sphi[rank], sslope[rank], in_half[rank]
    first = np.r_[True, sp[1:] != sp[:-1]] if sp.size else np.zeros(0, dtype=bool)
    sp, sphi, sslope = sp[first], sphi[first], sslope[first]
    vs = trig_eval(v[sp], sphi)
    vx, vy = -vs * np.sin(sphi), vs * np.cos(sphi)
    heading = np.full(n, np.nan)
    course = np.full(n, np.nan)
    speed = np.full(n, np.nan)
    tau = np.full(n, np.nan)
    heading[sp] = np.mod(sphi, np.pi)
    course[sp] = np.arctan2(vy, vx)
    speed[sp] = np.hypot(vx, vy)
    with np.errstate(divide='ignore'):
        tau[sp] = np.where(sslope == 0, np.inf, 1.0 / np.abs(sslope))
    straight = np.zeros(n, dtype=bool)
    straight[sp] = True
    regime = np.where(still, 2, np.where(straight, 0, 1))
    heading[still], course[still], tau[still] = np.nan, np.nan, np.nan
    speed[still] = 0.0
    return RectilinearMap(regime=regime, heading=heading, course=course, speed=speed,
                          time_constant=tau, n_states=n_states)
