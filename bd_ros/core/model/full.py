"""Direct simulation of the full (non-averaged) equations, resolving every forcing period.

Equations (physics.md section 2; the paper's eqs. forces-Stokes, sum-forces, sum-torques and
eqns-reactions-A with the consistent ``-(kappa/2) l_t`` coefficient)::

    F1 = -R1 x1' + delta kappa S x2',   F2 = -R2 x2' + delta kappa S x1',   S = (I + n n^T)/l
    F1 + F2 = 0,   m g.sigma = Fm.sigma,   m g.n + k (l - 1) = Fm.n (spring),   Fm = (R2 F1 - R1 F2)/2

with ``x1 = X + r1 l n``, ``x2 = X - r2 l n``, ``m = eps alpha``. All are linear in the rates.
In the body frame ``(n, sigma)`` the matrix ``S`` is diagonal (``S n = 2n/l``, ``S sigma =
sigma/l``), so the 4x4 system splits into two 2x2 ones solved here in closed form:

    n:     V_n (1 - 2 delta kappa / l) + delta kappa Rm l' / (2 l) = 0
           m g_n + k (l - 1) = -(kappa/2) l' - (delta kappa / l) (Rm V_n + kappa l')
    sigma: V_s (1 - delta kappa / l) + delta kappa Rm phi' / 4 = 0
           l phi' + (delta / l) (Rm V_s + kappa l phi') = -2 m g_s / kappa

:func:`rates_linear_system` assembles the same equations generically and solves them with
``numpy.linalg.solve``; it is the independent reference (and the benchmark baseline). The
closed form itself lives in the compiled kernel :func:`bd_ros.core.model._kernels.full_rates`.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import _kernels
from .forcing import Forcing
from .params import Dimensionless

__all__ = ['FullModel', 'Stepper', 'rates_linear_system', 'periodic_initial_length']


def rates_linear_system(p: Dimensionless, f: Forcing, t: float, state) -> np.ndarray:
    """Rates ``(X', Y', phi'[, l'])`` by solving physics.md section 2's balances directly.

    Reference implementation: builds the forces as linear functions of the unknown rates and
    solves the resulting 4x4 (spring) or 3x3 (rod) system with ``numpy.linalg.solve``.
    """
    X, Y, phi = state[0], state[1], state[2]
    kap, d, m = p.kappa, p.delta, p.m
    r1, r2 = p.R2 / 2, p.R1 / 2
    n = np.array([math.cos(phi), math.sin(phi)])
    sg = np.array([-math.sin(phi), math.cos(phi)])
    g = f.g(t)
    if p.robot_type == 'spring':
        l = state[3]
        unknowns = 4
    else:
        l = 1.0 + p.eps * float(f.lt_value(t))
        l_rate = p.eps * float(f.lt_rate(t))
        unknowns = 3
    S = (np.eye(2) + np.outer(n, n)) / l
    # Unknowns u = (Vx, Vy, phi', [l']). V and w = l' n + l phi' sigma are affine in u;
    # x1' = V + r1 w, x2' = V - r2 w (eq. notations).
    V_of = np.zeros((2, 4))
    V_of[0, 0] = V_of[1, 1] = 1.0
    w_of = np.zeros((2, 4))
    w_of[:, 2] = l * sg
    w_of[:, 3] = n
    w_const = np.zeros(2) if p.robot_type == 'spring' else l_rate * n
    x1 = V_of + r1 * w_of
    x2 = V_of - r2 * w_of
    F1 = -p.R1 * x1 + d * kap * S @ x2
    F2 = -p.R2 * x2 + d * kap * S @ x1
    F1c = -p.R1 * r1 * w_const - d * kap * S @ (r2 * w_const)
    F2c = p.R2 * r2 * w_const + d * kap * S @ (r1 * w_const)
    Fm = (p.R2 * F1 - p.R1 * F2) / 2
    Fmc = (p.R2 * F1c - p.R1 * F2c) / 2
    rows = [F1[0] + F2[0], F1[1] + F2[1], sg @ Fm]
    rhs = [-(F1c[0] + F2c[0]), -(F1c[1] + F2c[1]), m * (g @ sg) - sg @ Fmc]
    if p.robot_type == 'spring':
        rows.append(n @ Fm)
        rhs.append(m * (g @ n) + p.k * (l - 1.0))
    A = np.array(rows)[:, :unknowns]
    return np.linalg.solve(A, np.array(rhs))


def periodic_initial_length(p: Dimensionless, f: Forcing, phi: float, t0: float = 0.0) -> float:
    """Length on the spring's periodic response at ``t0`` for a frozen axis ``phi``.

    ``l - 1 = eps lt`` with ``lt`` from eq. eqn-l-A; starting there skips the initial
    ``exp(-K t)`` transient of a start at rest length.
    """
    from .forcing import spring_lt_harmonics
    lt = spring_lt_harmonics(p, f, phi)
    return 1.0 + p.eps * float((lt * np.exp(1j * f.orders * t0)).sum().real)


class FullModel:
    """The full equations for one robot and forcing, integrated with DOP853.

    Parameters
    ----------
    p : Dimensionless
    f : Forcing

    The state is ``(x, y, phi, l)`` for the spring robot and ``(x, y, phi)`` for the rod
    (whose length is prescribed). Time is dimensionless (forcing period ``2 pi``). The rates
    and the integrator are the compiled kernels of :mod:`bd_ros.core.model._kernels`.
    """

    def __init__(self, p: Dimensionless, f: Forcing):
        self.p, self.forcing = p, f
        self.n_state = 4 if p.robot_type == 'spring' else 3
        self._c = _kernels.pack_params(p)
        self._h = _kernels.pack_forcing(f)

    def set_external(self, velocity=None, sphere_forces=None) -> None:
        """Add a background velocity ``(ux, uy)`` and forces ``(f1x, f1y, f2x, f2y)`` on the
        spheres (dimensionless; ``None`` for both: none, exactly the equations above).

        The forces act through the drag of the spheres without their hydrodynamic
        interaction (docs/noise.md section 1). They hold until the next call, also for a
        :class:`Stepper` already made.
        """
        base = self._c[:8]
        if velocity is None and sphere_forces is None:
            self._c = base.copy() if self._c.size > 8 else self._c
            return
        if self._c.size == 8:
            self._c = np.concatenate([base, np.zeros(6)])
        self._c[8:10] = (0.0, 0.0) if velocity is None else velocity
        self._c[10:14] = (0.0,) * 4 if sphere_forces is None else sphere_forces

    def rates(self, t: float, state) -> np.ndarray:
        """``(X', Y', phi'[, l'])`` at time ``t``."""
        return _kernels.full_rates(float(t), np.asarray(state, dtype=float), self._c, self._h)

    def initial_state(self, x: float = 0.0, y: float = 0.0, phi: float = 0.0,
                      on_periodic_orbit: bool = False, t0: float = 0.0) -> np.ndarray:
        """A state at ``(x, y, phi)``: the spring at rest length, or on its periodic orbit."""
        if self.p.robot_type == 'rod':
            return np.array([x, y, phi], dtype=float)
        l = periodic_initial_length(self.p, self.forcing, phi, t0) if on_periodic_orbit else 1.0
        return np.array([x, y, phi, l], dtype=float)

    def integrator(self, state0, t0: float = 0.0, rtol: float = 1e-10, atol: float = 1e-13
                   ) -> 'Stepper':
        """A :class:`Stepper` started at ``(t0, state0)`` for stepwise use."""
        return Stepper(self, state0, t0, rtol, atol)

    def simulate(self, state0, t_eval, t0: float = 0.0, rtol: float = 1e-10,
                 atol: float = 1e-13, progress: Callable[[float], None] | None = None
                 ) -> np.ndarray:
        """States at the times ``t_eval`` (ascending, ``>= t0``), shape ``(len, n_state)``.

        ``progress(fraction)`` is called every few percent of the run, if given.
        """
        t_eval = np.asarray(t_eval, dtype=float).ravel()
        if t_eval.size and (t_eval[0] < t0 or np.any(np.diff(t_eval) < 0)):
            raise ValueError('t_eval must be ascending and start at or after t0')
        stepper = self.integrator(state0, t0, rtol, atol)
        if progress is None:
            return stepper.advance_to(t_eval)
        chunks = np.array_split(t_eval, min(max(t_eval.size, 1), 50))
        out = []
        span = max(t_eval[-1] - t0, 1e-300) if t_eval.size else 1.0
        for chunk in chunks:
            if chunk.size:
                out.append(stepper.advance_to(chunk))
                progress((chunk[-1] - t0) / span)
        return np.concatenate(out) if out else np.empty((0, self.n_state))

    def period_means(self, state0, n_periods: int, t0: float = 0.0, samples: int = 16,
                     rtol: float = 1e-12, atol: float = 1e-15):
        """Per-period mean rotation rate and velocity, each at the period's mean heading.

        Integrates ``n_periods`` whole periods and, for each, returns the heading averaged over
        the period (trapezoid on ``samples`` points, spectrally accurate for the periodic part)
        together with ``dphi`` and ``dX`` over the period divided by ``2 pi``: the quantities
        the averaged model predicts as functions of the mean heading.

        Returns
        -------
        phi_mean : ndarray, shape (n_periods,)
        rotation_rate : ndarray, shape (n_periods,)
        velocity : ndarray, shape (n_periods, 2)
        final_state : ndarray, shape (n_state,)
        """
        T = 2 * np.pi
        t = t0 + np.arange(1, n_periods * samples + 1) * (T / samples)
        ys = np.vstack([np.asarray(state0, dtype=float)[None, :],
                        self.simulate(state0, t, t0, rtol, atol)])
        phi = ys[:, 2]
        per = phi[:-1].reshape(n_periods, samples)
        ends = phi[samples::samples]
        phi_mean = (per.sum(axis=1) - 0.5 * per[:, 0] + 0.5 * ends) / samples
        idx = np.arange(0, n_periods * samples + 1, samples)
        rot = np.diff(phi[idx]) / T
        vel = np.diff(ys[idx, :2], axis=0) / T
        return phi_mean, rot, vel, ys[-1]


class Stepper:
    """Stepwise DOP853 integration of a :class:`FullModel`, keeping the step size between calls.

    Attributes ``t`` and ``y`` hold the current time and state.
    """

    def __init__(self, model: FullModel, state0, t0: float, rtol: float, atol: float):
        self.model = model
        self.t = float(t0)
        self.y = np.array(state0, dtype=float)
        if self.y.shape != (model.n_state,) or not np.all(np.isfinite(self.y)):
            raise ValueError(f'state must be {model.n_state} finite numbers, got {state0!r}')
        self.rtol, self.atol = rtol, atol
        self._h_abs = 0.0           # 0: let the kernel choose the first step
        self.n_rhs = 0

    def advance_to(self, t_out) -> np.ndarray:
        """Integrate through the ascending times ``t_out``; return the states there."""
        t_out = np.atleast_1d(np.asarray(t_out, dtype=float))
        if t_out.size == 0:
            return np.empty((0, self.y.size))
        if t_out[0] < self.t:
            raise ValueError(f'cannot integrate backwards from t = {self.t} to {t_out[0]}')
        m = self.model
        Y, self._h_abs, nfev, ok = _kernels.integrate_dop853(
            self.y, self.t, t_out, m._c, m._h, self.rtol, self.atol, self._h_abs)
        self.n_rhs += nfev
        if not ok:
            raise RuntimeError(f'full-model integration failed (step size underflow) after '
                               f't = {self.t:.6g}')
        self.t, self.y = float(t_out[-1]), Y[-1].copy()
        return Y
