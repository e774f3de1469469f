"""Averaged response of a cell of spring robots to one shared elliptic forcing, vectorized.

All robots of a cell feel the same forcing ``g = (-a sin wt, b cos wt)`` and the same commanded
stiffness ``s``; robot ``i``'s spring has ``stiffness_scale_i * s`` (physics.md sec. 6). For the
elliptic forcing the corrected averaged model (physics.md secs. 3 and 4) reduces, per robot, to

    dphi/dt = C (d sin 2phi + 2abK),               C = eps^2 gamma^2 K / (4 (1 + K^2))
    dX/dt   = (P + Q sin 2phi) sigma(phi),         d = a^2 - b^2

(SI after the scales ``omega``, ``L omega``), whose heading equation is Adler's equation in
``psi = 2 phi`` and is solved in closed form; a segment of constant forcing then costs a
quadrature of the velocity over the heading transient only (docs/ensemble.md, sec. 2).
:class:`CellResponse` evaluates this for arrays of forcings and robots at once: the planner of
:mod:`bd_ros.core.control.ensemble` rolls out hundreds of candidate plans per call with it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..model.params import G_SCALE, RobotParams, finite_number
from . import _response_kernel as _kernel
from ._response_kernel import HAVE_NUMBA

__all__ = ['ModelRobot', 'CellResponse']

#: Heading deviations below ``exp(-SETTLE_LOG)`` of the initial one count as settled: the
#: rest of a segment is travelled at the stable state's velocity.
SETTLE_LOG = 14.0
#: Locking is treated as exact within this of the threshold ``|rho| = 1`` (saddle-node).
_RHO_MAX = 1.0 - 1e-9
#: Composite Gauss-Legendre rule on [0, 1] for the transient (panels x nodes).
_PANELS, _NODES = 4, 8


def _unit_rule() -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(_NODES)
    edges = np.linspace(0.0, 1.0, _PANELS + 1)
    nodes = np.concatenate([lo + (hi - lo) * (x + 1) / 2 for lo, hi in zip(edges, edges[1:])])
    weights = np.concatenate([(hi - lo) * w / 2 for lo, hi in zip(edges, edges[1:])])
    return nodes, weights


_QN, _QW = _unit_rule()


@dataclass(frozen=True)
class ModelRobot:
    """One robot of a cell as a planner models it.

    Parameters
    ----------
    params : RobotParams
        The robot (spring only); its own ``stiffness_n_m`` is not used.
    stiffness_scale : float
        Its spring's stiffness relative to the commanded one (``>= 0``).
    """

    params: RobotParams
    stiffness_scale: float = 1.0

    def __post_init__(self):
        if not isinstance(self.params, RobotParams):
            raise ValueError(f'params must be a RobotParams, got {type(self.params).__name__}')
        if self.params.robot_type != 'spring':
            raise ValueError('ensemble planning models spring robots only '
                             f'(got robot_type {self.params.robot_type!r})')
        if finite_number('stiffness_scale', self.stiffness_scale) < 0:
            raise ValueError(f'stiffness_scale must be >= 0, got {self.stiffness_scale!r}')


class CellResponse:
    """Closed-form averaged response of several spring robots to shared forcings.

    Forcing arguments ``a``, ``b`` [m/s^2] and ``s`` (commanded stiffness [N/m]) are arrays of
    one common shape ``S`` (scalars allowed); per-robot results have shape ``S + (N,)``.

    Parameters
    ----------
    robots : sequence of ModelRobot
        All in one fluid: equal ``omega_rad_s``.
    """

    def __init__(self, robots: Sequence[ModelRobot]):
        robots = list(robots)
        if not robots:
            raise ValueError('robots must not be empty')
        for i, r in enumerate(robots):
            if not isinstance(r, ModelRobot):
                raise ValueError(f'robots[{i}] must be a ModelRobot, got {type(r).__name__}')
        omega = robots[0].params.omega_rad_s
        if any(abs(r.params.omega_rad_s - omega) > 1e-9 * omega for r in robots):
            raise ValueError('robots of one cell share the forcing: omega_rad_s must be equal')
        self.robots = tuple(robots)
        self.omega = float(omega)
        dims = [r.params.dimensionless() for r in robots]
        self.eps2 = np.array([p.eps ** 2 for p in dims])
        self.gamma = np.array([p.gamma for p in dims])
        self.mu = np.array([p.mu for p in dims])
        self.kappa = np.array([p.kappa for p in dims])
        #: ``K = K_per_stiffness * s`` (eq. eqn-l-A with the robot's own spring).
        self.K_per_stiffness = np.array(
            [2.0 * r.stiffness_scale / (r.params.stiffness_scale_n_m * p.kappa)
             for r, p in zip(robots, dims)])
        self.velocity_scale = np.array([r.params.velocity_scale_m_s for r in robots])
        #: Straight-line speed [m/s] per unit of the dimensionless ``|ab|``:
        #: ``eps^2 |mu gamma| / 2`` times ``L omega`` (physics.md sec. 4).
        self.speed_per_ab = 0.5 * np.abs(self.eps2 * self.mu * self.gamma) * self.velocity_scale

    @property
    def n(self) -> int:
        return len(self.robots)

    # ------------------------------------------------------------------ coefficients
    def coefficients(self, a, b, s) -> dict[str, np.ndarray]:
        """Per-robot coefficients, each of shape ``S + (N,)``.

        ``wpsi``, ``nu`` [rad/s]: ``dpsi/dt = wpsi + nu sin psi`` with ``psi = 2 phi``;
        ``P``, ``Q`` [m/s]: velocity ``(P + Q sin 2phi) sigma(phi)``; ``K``.
        """
        a, b, s = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float),
                                      np.asarray(s, float))
        # Dimensionless amplitudes (params.G_SCALE) on a trailing robot axis.
        a, b, s = a[..., None] / G_SCALE, b[..., None] / G_SCALE, s[..., None]
        K = self.K_per_stiffness * s
        den = 1.0 + K * K
        C = self.omega * self.eps2 * self.gamma ** 2 * K / (4.0 * den)
        d, ab = a * a - b * b, a * b
        vel = self.eps2 * self.mu * self.gamma * self.velocity_scale
        return {
            'K': K,
            'wpsi': 4.0 * C * ab * K,
            'nu': 2.0 * C * d,
            # physics.md sec. 3: -(eps^2 mu / 2)(3U + gamma G), U and G of the ellipse (sec. 4).
            'P': -vel * ab * (K * K - 2.0) / (4.0 * den),
            'Q': -vel * 3.0 * K * d / (8.0 * den),
        }

    def rates(self, phi, a, b, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vx, vy, dphi/dt)`` [m/s, rad/s] of each robot at headings ``phi`` (``S + (N,)``)."""
        c = self.coefficients(a, b, s)
        phi = np.asarray(phi, float)
        vx, vy = _velocity(phi, c['P'], c['Q'])
        return vx, vy, 0.5 * (c['wpsi'] + c['nu'] * np.sin(2 * phi))

    # ------------------------------------------------------------------ headings
    def settled(self, phi, a, b, s, margin: bool = False):
        """Stable heading each robot settles on from ``phi`` (the copy whose basin holds it)
        and its velocity ``(S + (N,), S + (N, 2))``; NaN where the robot keeps turning or the
        forcing leaves it still. With ``margin``, also the angular distance [rad] of ``phi``
        from the nearest unstable heading (``S + (N,)``, NaN where it does not lock)."""
        c = self.coefficients(a, b, s)
        lock = _Lock(np.asarray(phi, float), c['wpsi'], c['nu'])
        h = np.where(lock.mask, lock.settled, np.nan)
        vx, vy = _velocity(h, c['P'], c['Q'])
        if margin:
            return h, np.stack([vx, vy], axis=-1), np.where(lock.mask, lock.margin, np.nan)
        return h, np.stack([vx, vy], axis=-1)

    def heading_after(self, phi, a, b, s, T) -> np.ndarray:
        """Each robot's heading after ``T`` seconds of the forcing ``(a, b, s)`` from
        ``phi`` (``S + (N,)``): the exact heading of :meth:`advance`, without the
        displacement."""
        c = self.coefficients(a, b, s)
        T = np.asarray(T, float)[..., None]
        phi, wpsi, nu, T = np.broadcast_arrays(np.asarray(phi, float), c['wpsi'], c['nu'], T)
        lock = _Lock(phi, wpsi, nu)
        rot = _Rotation(phi, wpsi, nu)
        return np.where(lock.mask, lock.at(T), np.where(rot.mask, rot.at(T), phi))

    # ------------------------------------------------------------------ segments
    def advance(self, x, y, phi, a, b, s, T, margin: bool = False):
        """State after ``T`` seconds (shape ``S``) of the forcing ``(a, b, s)``.

        ``x, y, phi`` broadcast to ``S + (N,)``. The heading is exact; the displacement is the
        quadrature of the velocity over the transient (or over the last partial turn, for a
        robot that keeps turning: a full turn returns it to where it was, physics.md sec. 6)
        plus the settled velocity times the rest of the segment.

        Returns ``(x, y, phi)`` and, with ``margin``, each robot's angular distance [rad]
        from the nearest unstable heading at the start (where a small heading error decides
        which copy it settles in; ``pi/2`` for a robot that does not lock).
        """
        c = self.coefficients(a, b, s)
        shape = c['K'].shape
        x, y, phi = (np.broadcast_to(np.asarray(v, float), shape) for v in (x, y, phi))
        T = np.broadcast_to(np.asarray(T, float)[..., None], shape)
        wpsi, nu, P, Q = c['wpsi'], c['nu'], c['P'], c['Q']
        lock = _Lock(phi, wpsi, nu)
        rot = _Rotation(phi, wpsi, nu)
        still = ~(lock.mask | rot.mask)
        with np.errstate(divide='ignore', invalid='ignore'):
            t_settle = np.where(lock.mask, (np.log(np.maximum(np.abs(lock.r0), 1.0)) + SETTLE_LOG)
                                / np.where(lock.mask, -lock.lam, 1.0), 0.0)
            full_turn = np.where(rot.mask, 4 * math.pi / np.where(rot.mask, np.abs(rot.Om), 1.0),
                                 math.inf)
        Tq = np.where(lock.mask, np.minimum(T, t_settle),
                      np.where(rot.mask, np.mod(T, full_turn), 0.0))
        tq = Tq[..., None] * _QN                                    # S + (N, nodes)
        hq = np.where(lock.mask[..., None], lock.at(tq), rot.at(tq))
        vqx, vqy = _velocity(hq, P[..., None], Q[..., None])
        dx = Tq * (vqx @ _QW)
        dy = Tq * (vqy @ _QW)
        # After the transient: the settled state (lock), or no motion at all (still: K = 0
        # or no forcing, where the robot keeps its heading and may still translate).
        tail = np.where(lock.mask, T - Tq, np.where(still, T, 0.0))
        h_tail = np.where(lock.mask, lock.settled, phi)
        tx, ty = _velocity(h_tail, P, Q)
        phi_end = np.where(lock.mask, lock.at(T), np.where(rot.mask, rot.at(T), phi))
        out = (x + dx + tail * tx, y + dy + tail * ty, phi_end)
        if margin:
            return out + (np.where(lock.mask, lock.margin, 0.5 * math.pi),)
        return out

    def rollout(self, x, y, phi, forcings, margin: bool = False):
        """State after a sequence of segments.

        ``forcings`` has shape ``B + (M, 4)``: ``(a, b, s, T)`` per segment; the state
        ``x, y, phi`` (``(N,)`` or ``B + (N,)``) is advanced through them in order. With
        ``margin``, also the start margins of :meth:`advance`, shape ``B + (M, N)``.
        """
        f = np.asarray(forcings, float)
        if HAVE_NUMBA and f.shape[-2] > 0:
            return self._rollout_compiled(x, y, phi, f, margin)
        return self._rollout_numpy(x, y, phi, f, margin)

    def _rollout_numpy(self, x, y, phi, f, margin: bool):
        """:meth:`rollout` segment by segment through :meth:`advance` (numpy over plans and
        robots at once)."""
        margins = []
        for j in range(f.shape[-2]):
            res = self.advance(x, y, phi, f[..., j, 0], f[..., j, 1], f[..., j, 2],
                               f[..., j, 3], margin=margin)
            x, y, phi = res[:3]
            if margin:
                margins.append(res[3])
        if margin:
            return x, y, phi, np.stack(margins, axis=-2)
        return x, y, phi

    def _rollout_compiled(self, x, y, phi, f, margin: bool):
        """:meth:`rollout` by the compiled loop of :mod:`._response_kernel` (the same
        formulas, element by element)."""
        batch = f.shape[:-2]
        shape = batch + (self.n,)
        B = int(np.prod(batch, dtype=int))
        x0, y0, p0 = (np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), shape)
                                           ).reshape(B, self.n) for v in (x, y, phi))
        X, Y, PHI, MARGIN = _kernel.rollout(
            x0, y0, p0, np.ascontiguousarray(f.reshape((B,) + f.shape[-2:])), G_SCALE,
            self.omega, self.K_per_stiffness, self.eps2, self.gamma, self.mu,
            self.velocity_scale, _QN, _QW, SETTLE_LOG, _RHO_MAX)
        out = (X.reshape(shape), Y.reshape(shape), PHI.reshape(shape))
        if margin:
            return out + (MARGIN.reshape(batch + MARGIN.shape[1:]),)
        return out


def _velocity(phi, P, Q):
    vs = P + Q * np.sin(2 * phi)
    return -vs * np.sin(phi), vs * np.cos(phi)


class _Lock:
    """Adler's equation ``dpsi/dt = wpsi + nu sin psi`` where ``|wpsi| <= |nu|``: fixed points
    ``sin psi = -rho``, the stable one where ``nu cos psi < 0``. With ``p = phi - psi_s/2``
    reduced into its basin ``(Delta - pi, Delta)``, ``sin p / sin(p - Delta)`` decays as
    ``exp(lam t)`` (docs/ensemble.md, sec. 2). Values where not locked are placeholders."""

    def __init__(self, phi, wpsi, nu):
        self.mask = (np.abs(wpsi) <= np.abs(nu)) & (nu != 0)
        safe_nu = np.where(self.mask, nu, 1.0)
        rho = np.clip(np.where(self.mask, wpsi / safe_nu, 0.0), -_RHO_MAX, _RHO_MAX)
        root = np.sqrt(1.0 - rho * rho)
        cs = -np.sign(safe_nu) * root
        psi_s = np.arctan2(-rho, cs)
        psi_u = np.arctan2(-rho, -cs)
        self.lam = -np.abs(safe_nu) * root
        delta = 0.5 * np.mod(psi_u - psi_s, 2 * math.pi)
        p0 = phi - 0.5 * psi_s
        k = np.floor((p0 - delta) / math.pi) + 1.0
        pr = p0 - k * math.pi
        den = np.minimum(np.sin(pr - delta), -1e-300)
        self.r0 = np.sin(pr) / den
        self.base = 0.5 * psi_s + k * math.pi
        self.sd, self.cd = np.sin(delta), np.cos(delta)
        self.settled = self.base
        self.margin = np.minimum(delta - pr, pr - (delta - math.pi))

    def at(self, t):
        """Heading after ``t`` (``t`` may carry one more trailing axis than the state)."""
        extra = np.ndim(t) > np.ndim(self.r0)
        ex = (lambda v: v[..., None]) if extra else (lambda v: v)
        with np.errstate(over='ignore', invalid='ignore'):
            r = ex(self.r0) * np.exp(ex(self.lam) * t)
            p = np.arctan2(-r * ex(self.sd), 1.0 - r * ex(self.cd))
        return ex(self.base) + p


class _Rotation:
    """Adler's equation where ``|wpsi| > |nu|``: the phase
    ``theta = atan((tan phi + nu/wpsi) / sqrt(1 - (nu/wpsi)^2))`` (continued across the poles)
    advances uniformly at ``Om / 2``, ``Om = wpsi sqrt(1 - (nu/wpsi)^2)``."""

    def __init__(self, phi, wpsi, nu):
        self.mask = np.abs(wpsi) > np.abs(nu)
        w = np.where(self.mask, wpsi, 1.0)
        self.rp = np.where(self.mask, nu / w, 0.0)
        self.sD = np.sqrt(1.0 - self.rp * self.rp)
        self.Om = w * self.sD
        n = np.round(phi / math.pi)
        q = phi - n * math.pi
        self.theta0 = n * math.pi + np.arctan2(np.sin(q) + self.rp * np.cos(q),
                                               self.sD * np.cos(q))

    def at(self, t):
        extra = np.ndim(t) > np.ndim(self.theta0)
        ex = (lambda v: v[..., None]) if extra else (lambda v: v)
        th = ex(self.theta0) + 0.5 * ex(self.Om) * t
        n = np.round(th / math.pi)
        tr = th - n * math.pi
        return n * math.pi + np.arctan2(ex(self.sD) * np.sin(tr) - ex(self.rp) * np.cos(tr),
                                        np.cos(tr))
