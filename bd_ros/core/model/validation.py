"""How far the averaged formulas are from the full model (used by tests, docs and bd-sim)."""
from __future__ import annotations

import numpy as np

from .averaged import averaged_rates
from .forcing import Forcing
from .full import FullModel
from .params import Dimensionless

__all__ = ['rate_errors']


def rate_errors(p: Dimensionless, f: Forcing, variant: str = 'averaged',
                headings=(-2.5, -1.0, 0.3, 1.6), settle_periods: int = 3) -> tuple[float, float]:
    """Relative error of the averaged mean rotation rate and drift velocity against the full
    model.

    At each starting heading the full model runs ``settle_periods`` periods (from the spring's
    periodic orbit, so the start transient dies), then one more period gives the full model's
    mean rotation rate and velocity, which are compared with the formula at the same mean
    heading. Errors are relative to the formula's largest magnitude over all headings.

    Returns
    -------
    rotation_error, velocity_error : float
    """
    fm = FullModel(p, f)
    grid = np.linspace(-np.pi, np.pi, 64)
    wg, vg = averaged_rates(p, f, grid, variant)
    w_scale, v_scale = np.abs(wg).max(), np.linalg.norm(vg, axis=1).max()
    ew, ev = 0.0, 0.0
    for phi in headings:
        state = fm.initial_state(phi=phi, on_periodic_orbit=True)
        *_, state = fm.period_means(state, settle_periods)
        phi_mean, rot, vel, _ = fm.period_means(state, 1, t0=settle_periods * 2 * np.pi)
        w, v = averaged_rates(p, f, phi_mean, variant)
        ew = max(ew, float(np.abs(rot - w).max() / w_scale))
        ev = max(ev, float(np.linalg.norm(vel - v, axis=1).max() / v_scale))
    return ew, ev
