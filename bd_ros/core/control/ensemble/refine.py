"""Refinement of an ensemble plan through the model, and its rounding to control periods.

A bounded Gauss-Newton (``scipy.optimize.least_squares``, trust region) on every segment's
``(th, log s, T)``, the Jacobian by forward differences evaluated as one batch of rollouts
(docs/ensemble.md, sec. 4, refinement): what removes the dither a straight-line plan leaves at
the goals.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from .cost import PlanCost

__all__ = ['refine', 'quantize']


def refine(cost: PlanCost, z0: np.ndarray, state, targets, max_nfev: int,
           fixed_durations: bool = False) -> tuple[np.ndarray, float]:
    """Gauss-Newton (scipy's bounded trust region) on the ``(th, log s, T)`` of the last
    refine_segments segments of plan ``z0`` (all of a shorter plan; ``fixed_durations``: on
    ``th`` and ``log s`` only), the Jacobian by differences
    evaluated as one batch of rollouts. Returns the better of the result and ``z0``, and its
    cost."""
    M = z0.shape[0]
    c0 = cost.of(z0, state, targets)
    if M == 0:
        return z0, c0
    tuning, tau_ref, ls = cost.tuning, cost.dictionary.tau_ref, cost.dictionary.ls
    scale = np.tile([1.0, 1.0, tau_ref], M)
    lo = np.tile([-0.5 * math.pi, ls[0], 0.0], M) / scale
    hi = np.tile([0.5 * math.pi, ls[1] + 1e-9, tuning.max_segment_taus * tau_ref], M) / scale
    free = np.ones(3 * M, bool)
    if fixed_durations:
        free[2::3] = False
    # A long plan's head is left as it is: what the refinement is for is the last forcings
    # through their transients, and the Jacobian's cost grows with the free parameters.
    free[:3 * max(M - tuning.refine_segments, 0)] = False
    n = int(free.sum())
    step = tuning.jacobian_step
    full0 = np.clip(z0.ravel() / scale, lo, hi)
    lo, hi = lo[free], hi[free]
    cache = {}

    def evaluate(u):
        key = u.tobytes()
        if key not in cache:
            # Steps away from the nearer bound, so that every point is inside.
            h = np.where(u + step <= hi, step, -step)
            U = np.tile(full0, (n + 1, 1))
            U[:, free] = np.vstack([u, u + h[:, None] * np.eye(n)])
            R = cost.residuals((U * scale).reshape(n + 1, M, 3), state, targets)
            cache.clear()
            cache[key] = (R[0], ((R[1:] - R[0]) / h[:, None]).T)
        return cache[key]

    res = least_squares(lambda u: evaluate(u)[0], full0[free],
                        jac=lambda u: evaluate(u)[1], bounds=(lo, hi), method='trf',
                        max_nfev=max_nfev, x_scale='jac')
    u = full0.copy()
    u[free] = res.x
    z = (u * scale).reshape(M, 3)
    c = cost.of(z, state, targets)
    return (z, c) if c <= c0 else (z0, c0)


def quantize(cost: PlanCost, period_s: float, z, state, targets):
    """Plan ``z`` with its durations in whole control periods (segments under half a period
    dropped), the forcings then refined for the rounded durations; the unrounded plan if
    rounding costs more than rounding_slack squared tolerances. ``z`` unchanged when the
    period is unknown (0)."""
    if period_s <= 0 or not z.shape[0]:
        return z
    q = z.copy()
    q[:, 2] = np.round(q[:, 2] / period_s) * period_s
    q = q[q[:, 2] > 0]
    q, cq = refine(cost, q, state, targets, max_nfev=cost.tuning.under_way_nfev,
                   fixed_durations=True)
    c = cost.of(z, state, targets)
    return q if cq <= c + cost.tuning.rounding_slack else z
