"""The planner's rollout compiled: :meth:`CellResponse.rollout` one element at a time.

:class:`~bd_ros.core.control.ensemble_response.CellResponse` states the closed-form segment of
the cell's averaged response with numpy over arrays of plans and robots; the planner's least
squares calls it thousands of times on small arrays (a few robots, a few dozen plans), where
numpy's cost per operation, not the arithmetic, is the time. :func:`rollout` is the same
formulas as scalar loops (Adler's equation locked or rotating, the Gauss-Legendre quadrature
of the velocity over the transient, the settled tail), for numba to compile: with the extra
``bd_ros[fast]`` the rollout runs compiled, without it ``CellResponse`` keeps its numpy form
(this loop in plain Python would be slower than numpy). The two agree to rounding
(tests/test_ensemble.py).
"""
from __future__ import annotations

import math

import numpy as np

from ..model._kernels import HAVE_NUMBA, njit

__all__ = ['HAVE_NUMBA', 'rollout']


@njit(cache=True)
def _velocity(h, P, Q):
    return _velocity_sc(math.sin(h), math.cos(h), P, Q)


@njit(cache=True)
def _velocity_sc(sh, ch, P, Q):
    """``(P + Q sin 2h) sigma(h)`` from ``sin h`` and ``cos h``."""
    vs = P + 2.0 * Q * sh * ch
    return -vs * sh, vs * ch


@njit(cache=True)
def _unit(yv, xv):
    """``(sin, cos)`` of ``atan2(yv, xv)`` without the angle."""
    r = math.sqrt(xv * xv + yv * yv)
    return yv / r, xv / r


@njit(cache=True)
def _rotating_phase(theta0, Om, t):
    """``(m, tr)``: the rotating phase ``theta0 + Om t / 2`` as ``m pi + tr``, ``|tr| <= pi/2``."""
    th = theta0 + 0.5 * Om * t
    m = np.rint(th / math.pi)
    return m, th - m * math.pi


@njit(cache=True)
def rollout(x0, y0, phi0, F, g_scale, omega, k_per_s, eps2, gamma, mu, vscale,
            qn, qw, settle_log, rho_max):
    """States after the segments ``F[b, j] = (a, b, s, T)`` of each plan ``b``, from
    ``x0[b, i], y0[b, i], phi0[b, i]``: ``(x, y, phi)`` of shape ``(B, N)`` and the start
    margins ``(B, M, N)``, as :meth:`CellResponse.rollout` with ``margin=True``."""
    B, M = F.shape[0], F.shape[1]
    N = x0.shape[1]
    X = np.empty((B, N))
    Y = np.empty((B, N))
    PHI = np.empty((B, N))
    MARGIN = np.empty((B, M, N))
    two_pi = 2.0 * math.pi
    for bi in range(B):
        for i in range(N):
            x = x0[bi, i]
            y = y0[bi, i]
            phi = phi0[bi, i]
            vel = eps2[i] * mu[i] * gamma[i] * vscale[i]
            for j in range(M):
                a = F[bi, j, 0] / g_scale
                b = F[bi, j, 1] / g_scale
                K = k_per_s[i] * F[bi, j, 2]
                T = F[bi, j, 3]
                den = 1.0 + K * K
                C = omega * eps2[i] * gamma[i] ** 2 * K / (4.0 * den)
                d = a * a - b * b
                ab = a * b
                wpsi = 4.0 * C * ab * K
                nu = 2.0 * C * d
                P = -vel * ab * (K * K - 2.0) / (4.0 * den)
                Q = -vel * 3.0 * K * d / (8.0 * den)
                dx = 0.0
                dy = 0.0
                if abs(wpsi) <= abs(nu) and nu != 0.0:
                    # Locked: the heading decays onto the stable state.
                    rho = min(max(wpsi / nu, -rho_max), rho_max)
                    root = math.sqrt(1.0 - rho * rho)
                    cs = -math.copysign(1.0, nu) * root
                    psi_s = math.atan2(-rho, cs)
                    psi_u = math.atan2(-rho, -cs)
                    lam = -abs(nu) * root
                    delta = 0.5 * ((psi_u - psi_s) % two_pi)
                    p0 = phi - 0.5 * psi_s
                    k = math.floor((p0 - delta) / math.pi) + 1.0
                    pr = p0 - k * math.pi
                    r0 = math.sin(pr) / min(math.sin(pr - delta), -1e-300)
                    base = 0.5 * psi_s + k * math.pi
                    sd = math.sin(delta)
                    cd = math.cos(delta)
                    MARGIN[bi, j, i] = min(delta - pr, pr - (delta - math.pi))
                    t_settle = (math.log(max(abs(r0), 1.0)) + settle_log) / (-lam)
                    Tq = min(T, t_settle)
                    sb = math.sin(base)
                    cb = math.cos(base)
                    for q in range(qn.shape[0]):
                        # The heading base + atan2(-r sd, 1 - r cd), by its sine and cosine.
                        r = r0 * math.exp(lam * Tq * qn[q])
                        sp, cp = _unit(-r * sd, 1.0 - r * cd)
                        vx, vy = _velocity_sc(sb * cp + cb * sp, cb * cp - sb * sp, P, Q)
                        dx += qw[q] * vx
                        dy += qw[q] * vy
                    tx, ty = _velocity(base, P, Q)
                    tail = T - Tq
                    r = r0 * math.exp(lam * T)
                    phi_end = base + math.atan2(-r * sd, 1.0 - r * cd)
                elif abs(wpsi) > abs(nu):
                    # Rotating: the phase advances uniformly; the last partial turn counts.
                    rp = nu / wpsi
                    sD = math.sqrt(1.0 - rp * rp)
                    Om = wpsi * sD
                    n = np.rint(phi / math.pi)
                    q0 = phi - n * math.pi
                    theta0 = n * math.pi + math.atan2(math.sin(q0) + rp * math.cos(q0),
                                                      sD * math.cos(q0))
                    MARGIN[bi, j, i] = 0.5 * math.pi
                    Tq = T % (4.0 * math.pi / abs(Om))
                    for q in range(qn.shape[0]):
                        # The heading m pi + atan2(sD sin tr - rp cos tr, cos tr): its sine
                        # and cosine change sign with m.
                        m, tr = _rotating_phase(theta0, Om, Tq * qn[q])
                        st = math.sin(tr)
                        ct = math.cos(tr)
                        sp, cp = _unit(sD * st - rp * ct, ct)
                        if m % 2.0 != 0.0:
                            sp, cp = -sp, -cp
                        vx, vy = _velocity_sc(sp, cp, P, Q)
                        dx += qw[q] * vx
                        dy += qw[q] * vy
                    tx, ty = 0.0, 0.0
                    tail = 0.0
                    m, tr = _rotating_phase(theta0, Om, T)
                    phi_end = m * math.pi + math.atan2(sD * math.sin(tr) - rp * math.cos(tr),
                                                       math.cos(tr))
                else:
                    # Still (no spring or no forcing): the heading stays, the robot may drift.
                    MARGIN[bi, j, i] = 0.5 * math.pi
                    Tq = 0.0
                    tx, ty = _velocity(phi, P, Q)
                    tail = T
                    phi_end = phi
                x = x + Tq * dx + tail * tx
                y = y + Tq * dy + tail * ty
                phi = phi_end
            X[bi, i] = x
            Y[bi, i] = y
            PHI[bi, i] = phi
    return X, Y, PHI, MARGIN
