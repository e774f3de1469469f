"""Averaged (slow) dynamics of the BD-robot: rates, rectilinear states, long-run integration.

Two variants, both in physical (fast) dimensionless time ``t`` (physics.md section 3):

``averaged`` (corrected, the default)::

    dphi/dt = eps^2 gamma (U + gamma G)
    dX/dt   = -(eps^2 mu / 2) (3U + gamma G) sigma

``printed`` (the paper's eq. X-phi-final as printed, with ``s' = gamma eps^2 t``)::

    dphi/dt = eps^2 gamma (U - gamma G)
    dX/dt   = -eps^2 mu U sigma

Both rates are trigonometric polynomials in ``phi`` of degree 2 at most (``U`` is bilinear in
``n`` and ``sigma`` for the spring, linear for the rod), which :class:`MeanRates` exploits for
cheap exact evaluation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterable

import numpy as np

from ._kernels import advance_averaged, trig_py
from .angles import wrap_angle
from .forcing import Forcing, correlations
from .params import Dimensionless

__all__ = ['VARIANTS', 'REGIMES', 'MAX_TURN', 'averaged_rates', 'RateTable', 'MeanRates',
           'RectilinearState',
           'rectilinear_states', 'motion_regime', 'integrate_averaged', 'spring_elliptic_Phi',
           'spring_elliptic_headings', 'rod_elliptic_sin_phi0']

VARIANTS = ('averaged', 'printed')
#: A rotation rate within this many ulps of its largest coefficient counts as zero when the
#: rectilinear states are bracketed (rounding of the trigonometric polynomial).
ROOT_ZERO_ULPS = 8
#: What the averaged model predicts for a forcing (see :func:`motion_regime`).
REGIMES = ('straight', 'rotating', 'still')
#: Largest heading change [rad] of one RK4 sub-step (the default of :meth:`MeanRates.step`).
MAX_TURN = 0.01


def _check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    return variant


def averaged_rates(p: Dimensionless, f: Forcing, phi, variant: str = 'averaged'):
    """Mean rotation rate and drift velocity at axis angle ``phi``.

    Parameters
    ----------
    p : Dimensionless
    f : Forcing
    phi : float or array_like
        Mean axis angle(s).
    variant : {'averaged', 'printed'}

    Returns
    -------
    dphi_dt : ndarray, shape of ``phi``
    dX_dt : ndarray, shape ``phi.shape + (2,)``
    """
    _check_variant(variant)
    phi = np.asarray(phi, dtype=float)
    c = correlations(p, f, phi)
    e2, g = p.eps ** 2, p.gamma
    U, G = c['U'], c['G']
    if variant == 'averaged':
        dphi = e2 * g * (U + g * G)                     # physics.md sec. 3 (corrected)
        v_sigma = -0.5 * e2 * p.mu * (3 * U + g * G)
    else:
        dphi = e2 * g * (U - g * G)                     # eq. X-phi-final, as printed
        v_sigma = -e2 * p.mu * U
    sigma = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    return dphi, v_sigma[..., None] * sigma


@dataclass(frozen=True)
class RectilinearState:
    """A straight-line state: ``dphi/dt = 0`` at ``heading``.

    The fields are the averaged model's dimensionless values (lengths in rest lengths ``L``,
    time in ``1/omega``). :meth:`in_si` returns the same state carrying the robot's scales,
    whose ``*_rad``, ``*_m_s`` and ``*_s`` properties are then SI values; on a state without
    scales they raise ``ValueError``.

    Attributes
    ----------
    heading : float
        Axis angle ``phi0`` in ``(-pi, pi]``.
    stable : bool
        ``d(dphi/dt)/dphi < 0`` there.
    velocity : tuple of float
        Drift velocity ``dX/dt`` (dimensionless), perpendicular to the axis.
    slope : float
        ``d(dphi/dt)/dphi`` at ``heading`` (the linearised rate; 1/|slope| is the time constant).
    velocity_scale_m_s, time_scale_s : float or None
        ``L omega`` and ``1/omega`` of the robot (``None``: dimensionless only).
    """

    heading: float
    stable: bool
    velocity: tuple[float, float]
    slope: float
    velocity_scale_m_s: float | None = None
    time_scale_s: float | None = None

    @property
    def speed(self) -> float:
        return math.hypot(*self.velocity)

    @property
    def course(self) -> float:
        """Direction of travel, ``atan2(vy, vx)``."""
        return math.atan2(self.velocity[1], self.velocity[0])

    @property
    def time_constant(self) -> float:
        """Linear time constant ``1/|slope|`` of the approach to (or departure from) it."""
        return math.inf if self.slope == 0 else 1.0 / abs(self.slope)

    def in_si(self, velocity_scale_m_s: float, time_scale_s: float) -> 'RectilinearState':
        """The same state carrying the scales ``L omega`` [m/s] and ``1/omega`` [s]."""
        return replace(self, velocity_scale_m_s=float(velocity_scale_m_s),
                       time_scale_s=float(time_scale_s))

    def _scales(self) -> tuple[float, float]:
        if self.velocity_scale_m_s is None or self.time_scale_s is None:
            raise ValueError('a dimensionless rectilinear state has no SI values: use in_si()')
        return self.velocity_scale_m_s, self.time_scale_s

    @property
    def heading_rad(self) -> float:
        self._scales()
        return self.heading

    @property
    def course_rad(self) -> float:
        self._scales()
        return self.course

    @property
    def velocity_m_s(self) -> tuple[float, float]:
        v = self._scales()[0]
        return float(self.velocity[0]) * v, float(self.velocity[1]) * v

    @property
    def speed_m_s(self) -> float:
        return self.speed * self._scales()[0]

    @property
    def time_constant_s(self) -> float:
        """Linear time constant [s] (``inf`` where the slope is zero)."""
        return self.time_constant * self._scales()[1]


def _trig_projection(n: int) -> np.ndarray:
    """Rows projecting ``n`` equally spaced samples onto 1, cos, sin, cos 2, sin 2."""
    t = 2 * np.pi * np.arange(n) / n
    return np.vstack([np.full(n, 1.0 / n), (2.0 / n) * np.cos(t), (2.0 / n) * np.sin(t),
                      (2.0 / n) * np.cos(2 * t), (2.0 / n) * np.sin(2 * t)])


class RateTable:
    """The averaged rates of ``n`` robots in the one form every integrator steps with.

    Per robot, ``dphi/dt`` and the velocity along ``sigma = (-sin phi, cos phi)`` are
    ``c0 + a1 cos phi + b1 sin phi + a2 cos 2phi + b2 sin 2phi``; :attr:`W` and :attr:`V` hold
    their coefficients ``[c0, a1, b1, a2, b2]``, one row per robot, round-off residues below
    ``1e-15`` of a row's largest coefficient set to zero. :attr:`rate_bound` and
    :attr:`slope_bound` bound ``|dphi/dt|`` and ``|d2phi/dt dphi|`` (they choose the RK4
    sub-steps); :attr:`moving` is False for a robot whose coefficients all vanish.

    Parameters
    ----------
    W, V : array_like, shape (n, 5)
    """

    def __init__(self, W, V):
        W = np.array(W, dtype=float, ndmin=2)
        V = np.array(V, dtype=float, ndmin=2)
        for c in (W, V):
            scale = np.maximum(np.abs(c).max(axis=1, keepdims=True), 1e-300)
            c[np.abs(c) < 1e-15 * scale] = 0.0
        self.W, self.V = np.ascontiguousarray(W), np.ascontiguousarray(V)
        self.n = W.shape[0]
        self.rate_bound = np.abs(W).sum(axis=1)
        self.slope_bound = np.abs(W[:, 1:3]).sum(axis=1) + 2 * np.abs(W[:, 3:5]).sum(axis=1)
        self.moving = np.any(W != 0, axis=1) | np.any(V != 0, axis=1)

    def rates(self, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(dx/dt, dy/dt, dphi/dt)`` of every robot at its heading ``phi`` (shape ``(n,)``)."""
        cs, sn = np.cos(phi), np.sin(phi)
        vs = trig_py(*self.V.T, cs, sn)
        return -vs * sn, vs * cs, trig_py(*self.W.T, cs, sn)

    def rates_of(self, i: int, phi) -> tuple[float, float, float]:
        """:meth:`rates` of robot ``i`` alone at its heading ``phi`` (numpy scalars: the same
        operations)."""
        cs, sn = np.cos(phi), np.sin(phi)
        vs = trig_py(*self.V[i], cs, sn)
        return -vs * sn, vs * cs, trig_py(*self.W[i], cs, sn)

    def advance(self, x, y, phi, dts, extras, max_turn: float = MAX_TURN):
        """New arrays ``(x, y, phi)``: every robot through consecutive pieces, piece ``k``
        lasting ``dts[k]`` with the constant extra rates ``extras[k, i] = (dx/dt, dy/dt,
        dphi/dt)`` of robot ``i`` (shape ``(m, n, 3)``), by the one RK4
        (:func:`~bd_ros.core.model._kernels.averaged_pieces`)."""
        dts = np.ascontiguousarray(dts, dtype=float)
        if dts.size == 0:
            return (np.array(x, dtype=float), np.array(y, dtype=float),
                    np.array(phi, dtype=float))
        E = np.ascontiguousarray(extras, dtype=float).reshape(dts.size, self.n, 3)
        return advance_averaged(x, y, phi, self.W, self.V, self.rate_bound, self.slope_bound,
                                self.moving, max_turn, dts, E)


class MeanRates:
    """Exact, cheap evaluation of the averaged rates for one robot and forcing.

    ``dphi/dt`` and the velocity component along ``sigma`` are trigonometric polynomials of
    degree <= 2 in ``phi``; their coefficients are found once from 8 samples (exact), so each
    evaluation costs a few floating-point operations (used by the simulator on every tick).
    """

    _N = 8  # samples per turn: exact for degree <= 3

    def __init__(self, p: Dimensionless, f: Forcing, variant: str = 'averaged'):
        _check_variant(variant)
        self.p, self.forcing, self.variant = p, f, variant
        phi = 2 * np.pi * np.arange(self._N) / self._N
        dphi, v = averaged_rates(p, f, phi, variant)
        v_sigma = -v[:, 0] * np.sin(phi) + v[:, 1] * np.cos(phi)
        #: The coefficients, in the one form the integrators use (one robot).
        self.table = RateTable(self._PROJECTION @ dphi, self._PROJECTION @ v_sigma)
        self._w, self._v = self.table.W[0], self.table.V[0]
        # Plain floats for the per-call arithmetic (numpy scalars cost several times more).
        self._wt = tuple(float(c) for c in self._w)
        self._vt = tuple(float(c) for c in self._v)
        self.is_zero = not self.table.moving[0]
        self.rate_bound = float(self.table.rate_bound[0])
        self.slope_bound = float(self.table.slope_bound[0])

    #: Rows project N equally spaced samples onto 1, cos, sin, cos 2, sin 2 (the real DFT).
    _PROJECTION = _trig_projection(_N)

    def rotation_rate(self, phi: float) -> float:
        return trig_py(*self._wt, math.cos(phi), math.sin(phi))

    def slope(self, phi: float) -> float:
        w = self._wt
        return (-w[1] * math.sin(phi) + w[2] * math.cos(phi)
                - 2 * w[3] * math.sin(2 * phi) + 2 * w[4] * math.cos(2 * phi))

    def velocity(self, phi: float) -> tuple[float, float]:
        cs, sn = math.cos(phi), math.sin(phi)
        vs = trig_py(*self._vt, cs, sn)
        return -vs * sn, vs * cs

    def rhs(self, phi: float) -> tuple[float, float, float]:
        """``(dx/dt, dy/dt, dphi/dt)`` at ``phi`` (one cosine and one sine)."""
        cs, sn = math.cos(phi), math.sin(phi)
        vs = trig_py(*self._vt, cs, sn)
        return -vs * sn, vs * cs, trig_py(*self._wt, cs, sn)

    def step(self, x: float, y: float, phi: float, dt: float,
             max_turn: float = MAX_TURN, extra: tuple[float, float, float] | None = None
             ) -> tuple[float, float, float]:
        """Advance the state by ``dt`` with classical RK4 sub-steps.

        Sub-steps are small enough that the heading turns, and the linearised rate changes it,
        by at most ``max_turn`` rad per sub-step (local error ~ max_turn^5). The heading is
        continued, not wrapped: wrap what is reported (:func:`~bd_ros.core.model.angles.wrap_angle`).
        ``extra``, if given, is a constant rate ``(dx/dt, dy/dt, dphi/dt)`` added to the mean
        rates (a background velocity, a thermal term held over a noise cell).
        """
        return self.step_pieces(x, y, phi, (dt,), ((0.0, 0.0, 0.0) if extra is None
                                                   else extra,), max_turn)

    def step_pieces(self, x: float, y: float, phi: float, dts, extras,
                    max_turn: float = MAX_TURN) -> tuple[float, float, float]:
        """:meth:`step` through consecutive pieces: piece ``k`` lasts ``dts[k]`` with the
        constant extra rate ``extras[k] = (dx/dt, dy/dt, dphi/dt)``.

        The same result as calling ``step(..., dts[k], max_turn, extra=extras[k])`` piece by
        piece, in one call of the one RK4 (:meth:`RateTable.advance`): what the thermal noise,
        constant over each cell of its grid, costs per cell is then a few RK4 steps, not a
        Python call.
        """
        X, Y, P = self.table.advance((x,), (y,), (phi,), dts, extras, max_turn)
        return float(X[0]), float(Y[0]), float(P[0])

    def rectilinear_states(self) -> list[RectilinearState]:
        """All headings with ``dphi/dt = 0`` in ``(-pi, pi]``, sorted by heading."""
        if not np.any(self._w[1:]):
            return []  # no heading is singled out (no rotation at all, or rotation everywhere)
        grid = np.linspace(-np.pi, np.pi, 721)
        vals = np.array([self.rotation_rate(a) for a in grid])
        scale = np.abs(self._w).max()
        # A sample within rounding of zero is a root: the rate at +-pi evaluates to a few ulps
        # of opposite signs, so a root there shows no sign change in either end cell.
        zero = ROOT_ZERO_ULPS * np.finfo(float).eps * scale
        from scipy.optimize import brentq   # imported where used (see integrate_averaged)
        roots = []
        for i in range(len(grid) - 1):
            a, b, fa, fb = grid[i], grid[i + 1], vals[i], vals[i + 1]
            if abs(fa) <= zero:
                roots.append(a)
            elif fa * fb < 0:
                roots.append(brentq(self.rotation_rate, a, b, xtol=1e-15, rtol=1e-15))
            else:
                # A double root (tangency) between samples: a sampled local minimum of |rate|.
                mid = 0.5 * (a + b)
                if abs(self.rotation_rate(mid)) < 1e-12 * scale and not roots:
                    roots.append(mid)
        out = []
        for r in roots:
            h = wrap_angle(r)
            if any(abs(wrap_angle(h - s.heading)) < 1e-9 for s in out):
                continue
            slope = self.slope(h)
            out.append(RectilinearState(heading=h, stable=slope < 0,
                                        velocity=self.velocity(h), slope=slope))
        return sorted(out, key=lambda s: s.heading)


def rectilinear_states(p: Dimensionless, f: Forcing, variant: str = 'averaged'
                       ) -> list[RectilinearState]:
    """All rectilinear states of the averaged model, with stability and velocity.

    An empty list means no straight motion exists: the robot rotates (rotation regime), or the
    forcing is zero. See :func:`motion_regime`.
    """
    return MeanRates(p, f, variant).rectilinear_states()


def motion_regime(rates: MeanRates, states: Iterable[RectilinearState] | None = None) -> str:
    """What the averaged model predicts: one of :data:`REGIMES`.

    ``'still'`` when the rates vanish (no forcing), ``'straight'`` when a stable rectilinear
    state exists, ``'rotating'`` otherwise.

    Parameters
    ----------
    rates : MeanRates
        The robot and forcing (and variant).
    states : iterable of RectilinearState, optional
        ``rates.rectilinear_states()`` if already computed (SI or not); computed when omitted.
    """
    if rates.is_zero:
        return 'still'
    if states is None:
        states = rates.rectilinear_states()
    return 'straight' if any(s.stable for s in states) else 'rotating'


def integrate_averaged(p: Dimensionless, f: Forcing, state0, t_end: float, t_eval=None,
                       variant: str = 'averaged', rtol: float = 1e-11, atol: float = 1e-14):
    """Integrate the averaged model from ``state0 = (x, y, phi)`` over ``[0, t_end]``.

    Uses DOP853 on the exact :class:`MeanRates`. The heading equation is autonomous, so a
    rectilinear heading is an exact equilibrium: it does not drift however long the run.

    Returns
    -------
    t : ndarray, shape (n,)
    y : ndarray, shape (3, n)
        ``x, y`` and the heading wrapped to ``(-pi, pi]``.
    """
    # scipy is imported where it is used: its subpackages are slow to import, and the node
    # processes that import this module never need them.
    from scipy.integrate import solve_ivp
    rates = MeanRates(p, f, variant)

    def rhs(_t, s):
        return rates.rhs(s[2])

    sol = solve_ivp(rhs, (0.0, float(t_end)), np.asarray(state0, dtype=float), method='DOP853',
                    t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f'averaged integration failed: {sol.message}')
    y = sol.y.copy()
    y[2] = wrap_angle(y[2])
    return sol.t, y


# Closed forms for the paper's elliptic example (physics.md section 4), against which the tests
# check the general harmonic computation (the steering inverts its own, docs/model.md sec. 6).

def spring_elliptic_Phi(a: float, b: float, K: float, variant: str = 'averaged') -> float:
    """``Phi`` with ``sin 2 phi0 = Phi``: corrected ``-2abK/(a^2-b^2)``; printed
    ``2ab/(a^2-b^2) (2/K + K)`` (eq. elastic-mot). ``inf`` when ``a^2 = b^2``."""
    _check_variant(variant)
    d = a * a - b * b
    num = -2 * a * b * K if variant == 'averaged' else 2 * a * b * (2 / K + K)
    if d == 0:
        return math.copysign(math.inf, num) if num else 0.0
    return num / d


def spring_elliptic_headings(a: float, b: float, K: float, variant: str = 'averaged'
                             ) -> list[tuple[float, bool]]:
    """Closed-form rectilinear headings ``(phi0, stable)`` in ``(-pi, pi]`` for the spring."""
    Phi = spring_elliptic_Phi(a, b, K, variant)
    if not abs(Phi) <= 1:
        return []
    d = a * a - b * b
    out = []
    for two_phi in (math.asin(Phi), math.pi - math.asin(Phi)):
        # d/dphi of K/2 (a^2-b^2) sin 2phi  ~  K d cos 2phi: stable where it is negative.
        stable = K * d * math.cos(two_phi) < 0
        for h in (two_phi / 2, two_phi / 2 + math.pi):
            out.append((wrap_angle(h), stable))
    return sorted(out)


def rod_elliptic_sin_phi0(b: float, l0: float, gamma: float, variant: str = 'averaged'
                          ) -> float:
    """Rod, ``lt = l0 sin t``: ``sin phi0 = -gamma b / l0`` (corrected) or ``+gamma b / l0``."""
    _check_variant(variant)
    return (-1 if variant == 'averaged' else 1) * gamma * b / l0
