"""Time-sharing over the dictionary: candidate plans far from the goals.

For each copy pattern one or two dictionary forcings reach from the measured headings, the
family's velocities map dwell times linearly to displacements; non-negative least squares
(``scipy.optimize.nnls``) finds the dwell times, regularised by the duration and path terms, and
the transients' offsets found by rolling the plan out are fed back (docs/ensemble.md, sec. 4,
time-sharing).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from .cost import PlanCost

__all__ = ['timeshare_plans']


def _nnls(cost: PlanCost, V, D):
    """Dwell times ``t >= 0`` minimising
    ``|V t - D|^2 + (tol sum(t) / t_cap)^2 + sum_i (f path_i(t))^2`` (``f``: as in
    :meth:`PlanCost.path_residuals`; the last two keep ill-conditioned time-sharing from long
    detours); and that value in squared tolerances."""
    tol, t_cap = cost.tol, cost.t_cap
    miss = cost.path_error * np.hypot(V[0::2], V[1::2])   # (N, J): expected miss per s
    rows = np.vstack([V, tol / t_cap * np.ones(V.shape[1]), miss])
    rhs = np.concatenate([D.ravel(), np.zeros(1 + cost.n)])
    scale = np.maximum(np.abs(rows).max(axis=0), 1e-300)
    t, _ = nnls(rows / scale, rhs,
                maxiter=cost.tuning.nnls_iterations_per_column * rows.shape[1])
    t = t / scale
    resid = np.sum((V @ t - D.ravel()) ** 2) / tol ** 2
    return t, (resid + (t.sum() / t_cap) ** 2
               + np.sum((miss @ t) ** 2) / tol ** 2)


def timeshare_plans(cost: PlanCost, state, targets) -> list[np.ndarray]:
    """Plans of the best n_patterns copy patterns: the entry forcings, each held to settle,
    then the active dwell times in order of ellipse angle."""
    d, tuning = cost.dictionary, cost.tuning
    x, y, phi = state
    D = targets - np.stack([x, y], -1)
    scored = []
    for entry, fam, bits in d.entries(phi):
        idx, V = d.columns(fam, bits)
        if not len(idx):
            continue
        t, c = _nnls(cost, V, D)
        scored.append((c, entry, fam, bits, idx, V))
    scored.sort(key=lambda r: r[0])
    plans = []
    for c, entry, fam, bits, idx, V in scored[:tuning.n_patterns]:
        head = np.array([[*d.z[j], d.settle_time(j)] for j in entry])
        D_eff = D.copy()
        best = None
        for _ in range(tuning.transient_rounds):
            t, _ = _nnls(cost, V, D_eff)
            act = np.flatnonzero(t > tuning.min_dwell_taus * d.tau_ref)
            order = act[np.argsort(d.z[idx[act], 0])]
            body = np.array([[*d.z[idx[k]], t[k]] for k in order]).reshape(-1, 3)
            z = np.vstack([head, body])
            c_z, X = cost(z[None], state, targets)
            if best is None or c_z[0] < best[0]:
                best = (c_z[0], z)
            # Transient offsets: what the model does beyond the straight-line prediction.
            straight = (V @ t).reshape(cost.n, 2)
            D_eff = D - (X[0] - np.stack([x, y], -1) - straight)
        plans.append(best[1])
    return plans
