"""What the ensemble planner reports: which goals the physics forbids, and the status.

:func:`infeasibility` names goals that cannot be reached independently (no straight course
within the bounds, or a steering ratio shared with another robot whose goal asks another
ratio of displacements); :func:`status` is the JSON-safe status of one update
(docs/ensemble.md, sec. 5).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ...model.angles import wrap_angle
from ..ensemble_response import CellResponse
from .dictionary import ForcingDictionary

__all__ = ['infeasibility', 'status']


def infeasibility(dictionary: ForcingDictionary, names: Sequence[str], tolerance_m: float,
                  same_ratio_rtol: float, poses, targets, has_goal) -> dict[Any, str]:
    """Goals that cannot be reached independently, with the reason (keys: robot index)."""
    out: dict[Any, str] = {}
    m = dictionary.model
    n = m.n
    vel = m.eps2 * m.mu * m.gamma * m.velocity_scale
    ok = np.isfinite(dictionary.heading) & (np.hypot(*dictionary.velocity.T).T > 0)
    for i in range(n):
        if not has_goal[i]:
            continue
        if vel[i] == 0:
            out[i] = (f'robot {names[i]} does not travel (equal spheres or no excess '
                      'mass)')
        elif not ok[:, i].any():
            out[i] = (f'robot {names[i]}: no straight course within the bounds (no '
                      'forcing '
                      'allowed gives it a stable straight-line state: it turns for ever, '
                      'or its spring gives it no preferred heading)')
    D = targets - poses[:, :2]
    for i in range(n):
        for j in range(i + 1, n):
            if not (has_goal[i] or has_goal[j]) or vel[i] == 0 or vel[j] == 0:
                continue
            ki, kj = m.K_per_stiffness[i], m.K_per_stiffness[j]
            if abs(ki - kj) > same_ratio_rtol * max(ki, kj):
                continue
            c = vel[j] / vel[i]
            gap = float(np.hypot(*(D[j] - c * D[i])))
            if gap > tolerance_m * (1 + abs(c)):
                why = (f'robots {names[i]} and {names[j]} have the same '
                       'steering ratio K/stiffness '
                       f'({ki:.4g} m/N): they settle on the same headings and their '
                       f'straight-line displacements stay in the ratio {c:.3g}; the '
                       f'goals need {gap * 1e6:.1f} um more than that allows')
                for r in (i, j):
                    if has_goal[r]:
                        out[r] = (out[r] + '; ' if r in out else '') + why
    return out


def status(model: CellResponse, names: Sequence[str], tolerance_m: float, mode: str,
           forcing, state, targets, has_goal, dist, predicted, reasons,
           plan: dict[str, Any]) -> dict[str, Any]:
    """The status of one update (keys: see :meth:`EnsemblePlanner.update`); ``plan`` holds
    its plan keys (``plan_step`` ... ``plans_made``)."""
    a, b, s = forcing
    h, _ = model.settled(state[2], a, b, s)
    c = model.coefficients(a, b, s)
    lock = np.abs(c['wpsi']) <= np.abs(c['nu'])
    moving = (c['wpsi'] != 0) | (c['nu'] != 0)
    err = np.hypot(*(predicted - targets).T)
    robots = []
    for i in range(model.n):
        copy, stable = None, None
        if np.isfinite(h[i]):
            w = wrap_angle(float(h[i]))
            stable = w if -0.5 * math.pi < w <= 0.5 * math.pi else wrap_angle(w - math.pi)
            copy = 0 if abs(wrap_angle(w - stable)) < 1e-6 else 1
        # A plan that misses is the search's state, not the physics': "feasible" is
        # false only where the physics or the bounds forbid the goal (infeasibility).
        planner_miss = (mode in ('planning', 'waiting', 'best_effort') and has_goal[i]
                        and err[i] > tolerance_m and i not in reasons)
        reason = reasons.get(i, '')
        search = ''
        if planner_miss:
            search = (f'{"no plan found" if mode == "best_effort" else "no plan found yet"}'
                      f' brings robot {names[i]} within the tolerance: the best so far '
                      f'leaves it {err[i] * 1e6:.1f} um from its goal')
        robots.append({
            'has_goal': bool(has_goal[i]),
            'distance_to_goal_m': float(dist[i]),
            'reached': bool(has_goal[i] and dist[i] <= tolerance_m),
            'predicted_error_m': float(err[i]),
            'copy': copy, 'stable_heading_rad': stable,
            'regime': ('still' if not moving[i] else 'straight' if lock[i] else 'rotating'),
            'feasible': not reason, 'reason': reason, 'search': search,
        })
    cell_reason = reasons.get('cell', '')
    all_reasons = [r['reason'] for r in robots if r['reason']] + (
        [cell_reason] if cell_reason else [])
    searches = [r['search'] for r in robots if r['search']]
    return {
        'mode': mode, 'forcing': [a, b, s],
        'feasible': not all_reasons, 'reason': '; '.join(dict.fromkeys(all_reasons)),
        'searching': bool(searches), 'search': '; '.join(searches),
        **plan,
        'robots': robots,
    }
