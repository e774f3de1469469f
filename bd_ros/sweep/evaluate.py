"""What one sweep point is in the core's terms, and the computation of a batch of points.

:class:`Problem` is everything a worker needs besides the points themselves (mode, base
values, model, duration); it is small and picklable, so a batch travels to a pool process or a
Dask worker as ``(problem, point indices, their varied values)`` and :func:`compute_batch`
returns its table rows. A point is built exactly as ``bd-sim`` builds the same case: an SI
point through :func:`bd_ros.config.robot_from_values` and
:meth:`~bd_ros.core.model.params.RobotParams.dimensionless` (velocities scale by ``L omega``, times
by ``1/omega``), a dimensionless one through :class:`~bd_ros.core.model.params.Dimensionless`; the
forcing is the elliptic one, ``a`` and ``b`` in units of ``G_SCALE``.

Averaged and printed models: the whole batch at once, :mod:`bd_ros.core.model.maps`. Full model (and
``compare``, the same run): one :meth:`~bd_ros.core.model.full.FullModel.period_means` run per point
from the spring's periodic orbit at the initial heading; per forcing period after a warm-up,
the measured mean rotation rate and velocity against the averaged model's at that period's
mean heading (docs/sweep.md, "Validity columns").
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from bd_ros.core.model.maps import (GroupArrays, mean_rate_coefficients, rectilinear_map,
                              trig_eval)
from bd_ros.core.model.params import G_SCALE, Dimensionless

__all__ = ['Problem', 'PointError', 'resolve', 'compute_batch', 'result_columns',
           'FULL_RTOL']

#: Relative tolerance of the full model's runs (DOP853): far below the O(eps) differences
#: between the full and the averaged rates that a validity map shows.
FULL_RTOL = 1e-11
_FULL_ATOL = 1e-14
_SAMPLES_PER_PERIOD = 16        # for each period's mean heading (trapezoid, spectral)
_TRANSIENT_TIME_CONSTANTS = 12  # spring transient left out: exp(-12) ~ 6e-6 of it remains


class PointError(ValueError):
    """A point whose values the core rejects (``index`` is the point's row)."""

    def __init__(self, index: int, message: str):
        super().__init__(message)
        self.index = index


def _units(mode: str) -> dict[str, str]:
    si = mode == 'si'
    return {'speed': 'speed_m_s' if si else 'speed', 'tau': 'time_constant_s' if si
            else 'time_constant', 'rate': 'rad_s' if si else 'rad_per_time',
            'vel': 'm_s' if si else 'L_omega'}


def result_columns(mode: str, model: str) -> tuple[str, ...]:
    """Result column names of a sweep (besides ``point`` and the varied parameters)."""
    u = _units(mode)
    cols = ('regime', 'heading_rad', 'course_rad', u['speed'], u['tau'], 'n_states')
    if model in ('full', 'compare'):
        r, v = u['rate'], u['vel']
        cols += ('full_heading_rad', f'full_rotation_rate_{r}', f'full_velocity_x_{v}',
                 f'full_velocity_y_{v}', f'averaged_rotation_rate_{r}',
                 f'averaged_velocity_x_{v}', f'averaged_velocity_y_{v}',
                 'rotation_rate_error', 'velocity_error', 'periods', 'warmup_periods',
                 'error')
    return cols


@dataclass(frozen=True)
class Problem:
    """A sweep without its points: ``mode`` 'si' or 'dimensionless', the base values (the
    dynamics_node parameters, or the dimensionless groups), model and duration (s, or 1/omega
    for a dimensionless base)."""

    mode: str
    base: Mapping[str, Any]
    model: str
    duration: float


@dataclass(frozen=True)
class Resolved:
    """Points in the core's terms: groups, elliptic forcing (dimensionless), initial heading,
    and the scales that turn the paper's units into the table's."""

    groups: GroupArrays
    a: np.ndarray
    b: np.ndarray
    heading0: np.ndarray
    velocity_scale: np.ndarray
    omega: np.ndarray

    def params(self, i: int) -> Dimensionless:
        g = self.groups
        return Dimensionless(robot_type='spring' if g.spring[i] else 'rod', R1=g.R1[i],
                             R2=g.R2[i], delta=g.delta[i], eps=g.eps[i], alpha=g.alpha[i],
                             k=g.k[i])


def _column(columns: Mapping[str, np.ndarray], base: Mapping[str, Any], name: str, n: int
            ) -> np.ndarray:
    if name in columns:
        return np.asarray(columns[name])
    return np.full(n, base[name], dtype=object if isinstance(base[name], str) else float)


def _describe_point(columns: Mapping[str, np.ndarray], j: int) -> str:
    return ', '.join(f'{k}={columns[k][j]!r}' if isinstance(columns[k][j], str)
                     else f'{k}={float(columns[k][j]):.6g}' for k in columns)


def resolve(problem: Problem, columns: Mapping[str, np.ndarray], index: np.ndarray) -> Resolved:
    """The points ``index`` (rows of ``columns``, the varied values) in the core's terms.

    Raises :class:`PointError` for the first point whose values the core rejects, naming
    the point and its varied values.
    """
    from bd_ros import config

    n = len(index)
    base = problem.base
    if problem.mode == 'si':
        robot_names = [p.name for p in config.ROBOT_PARAMS]
    else:
        robot_names = ['robot_type', 'R1', 'R2', 'delta', 'eps', 'alpha', 'k']
    cols = {name: _column(columns, base, name, n) for name in robot_names}
    if problem.mode == 'dimensionless' and ('R1' in columns) != ('R2' in columns):
        # One radius varied: the other follows from R1 + R2 = 2, as with bd-sim's flags.
        if 'R1' in columns:
            cols['R2'] = 2.0 - cols['R1'].astype(float)
        else:
            cols['R1'] = 2.0 - cols['R2'].astype(float)
    # Robots repeat across a map (a forcing axis): build each distinct one once.
    keys = list(zip(*(cols[name].tolist() for name in robot_names)))
    distinct: dict[tuple, int] = {}
    inverse = np.empty(n, dtype=int)
    for j, key in enumerate(keys):
        inverse[j] = distinct.setdefault(key, len(distinct))
    dims, vscale, omega = [], [], []
    first_of = {v: j for j, v in reversed(list(enumerate(inverse)))}
    for key, u in distinct.items():
        values = dict(zip(robot_names, key))
        try:
            if problem.mode == 'si':
                robot = config.robot_from_values(values)
                dims.append(robot.dimensionless())
                vscale.append(robot.velocity_scale_m_s)
                omega.append(robot.omega_rad_s)
            else:
                dims.append(Dimensionless(**values))
                vscale.append(1.0)
                omega.append(1.0)
        except ValueError as exc:
            j = first_of[u]
            raise PointError(int(index[j]), f'point {int(index[j])} '
                             f'({_describe_point(columns, j)}): {exc}') from None
    g = GroupArrays.from_params(dims).take(inverse)
    if problem.mode == 'si':
        a = _column(columns, base, 'forcing_a_m_s2', n) / G_SCALE
        b = _column(columns, base, 'forcing_b_m_s2', n) / G_SCALE
        h0 = _column(columns, base, 'initial_heading_rad', n)
    else:
        a, b = _column(columns, base, 'a', n), _column(columns, base, 'b', n)
        h0 = _column(columns, base, 'heading', n)
    return Resolved(groups=g, a=a.astype(float), b=b.astype(float), heading0=h0.astype(float),
                    velocity_scale=np.asarray(vscale)[inverse], omega=np.asarray(omega)[inverse])


def _elliptic(a: np.ndarray, b: np.ndarray):
    """Order-1 harmonics of ``g = (-a sin t, b cos t)`` and the rod shape ``sin t``."""
    return (np.array([1]), (1j * a)[:, None], b.astype(complex)[:, None],
            np.full((a.size, 1), -1j))


def averaged_table(problem: Problem, r: Resolved, variant: str) -> dict[str, np.ndarray]:
    """The regime and stable state of every point (vectorized), in the table's units."""
    u = _units(problem.mode)
    w, v = mean_rate_coefficients(r.groups, *_elliptic(r.a, r.b), variant=variant)
    m = rectilinear_map(w, v)
    return {'regime': m.regime_names, 'heading_rad': m.heading, 'course_rad': m.course,
            u['speed']: m.speed * r.velocity_scale, u['tau']: m.time_constant / r.omega,
            'n_states': m.n_states.astype(np.int64)}


def _warmup_periods(p: Dimensionless, n_total: int) -> int:
    """Forcing periods left out of the measurement at the start of a run: the spring's
    length starts on its frozen-axis periodic orbit, off the true one by O(eps), and that
    transient (decaying as ``exp(-K t)``) moves the robot by an amount that, over a short
    run, rivals the mean drift. At most half the run."""
    if p.robot_type == 'rod':
        return 0
    if p.K <= 0:
        return n_total // 2
    return min(math.ceil(_TRANSIENT_TIME_CONSTANTS / (2 * math.pi * p.K)), n_total // 2)


def _full_point(problem: Problem, r: Resolved, i: int) -> dict[str, Any]:
    """One full-model run: per-period rates against the averaged ones, in the table's units."""
    from bd_ros.core.model.forcing import Forcing
    from bd_ros.core.model.full import FullModel

    p = r.params(i)
    f = Forcing.elliptic(float(r.a[i]), float(r.b[i]))
    tau_end = problem.duration * float(r.omega[i])
    n_total = max(2, int(round(tau_end / (2 * math.pi))))
    warmup = _warmup_periods(p, n_total)
    fm = FullModel(p, f)
    state0 = fm.initial_state(0.0, 0.0, float(r.heading0[i]), on_periodic_orbit=True)
    phi_mean, rot, vel, _ = fm.period_means(state0, n_total, samples=_SAMPLES_PER_PERIOD,
                                            rtol=FULL_RTOL, atol=_FULL_ATOL)
    phi_mean, rot, vel = phi_mean[warmup:], rot[warmup:], vel[warmup:]
    n_periods = n_total - warmup
    # The averaged rates at each period's mean heading (the point repeated per period).
    rows = np.full(n_periods, i)
    w, v = mean_rate_coefficients(r.groups.take(rows), *_elliptic(r.a[rows], r.b[rows]))
    rot_avg = trig_eval(w, phi_mean)
    vs = trig_eval(v, phi_mean)
    vel_avg = np.column_stack([-vs * np.sin(phi_mean), vs * np.cos(phi_mean)])
    with np.errstate(invalid='ignore', divide='ignore'):
        rot_err = math.sqrt(np.sum((rot - rot_avg) ** 2) / np.sum(rot_avg ** 2))
        vel_err = math.sqrt(np.sum((vel - vel_avg) ** 2) / np.sum(vel_avg ** 2))
    V, om = float(r.velocity_scale[i]), float(r.omega[i])
    return {'full_heading_rad': math.remainder(float(phi_mean[-1]), 2 * math.pi),
            'full_rotation_rate': float(rot.mean()) * om,
            'full_velocity': vel.mean(axis=0) * V,
            'averaged_rotation_rate': float(rot_avg.mean()) * om,
            'averaged_velocity': vel_avg.mean(axis=0) * V,
            'rotation_rate_error': rot_err, 'velocity_error': vel_err,
            'periods': n_periods, 'warmup_periods': warmup}


def full_table(problem: Problem, r: Resolved) -> dict[str, np.ndarray]:
    """The full model's columns of every point (one run each); a run that fails gives NaN
    and its message in ``error``."""
    u = _units(problem.mode)
    rate, vel = u['rate'], u['vel']
    n = r.a.size
    out = {name: np.full(n, np.nan) for name in (
        'full_heading_rad', f'full_rotation_rate_{rate}', f'full_velocity_x_{vel}',
        f'full_velocity_y_{vel}', f'averaged_rotation_rate_{rate}',
        f'averaged_velocity_x_{vel}', f'averaged_velocity_y_{vel}', 'rotation_rate_error',
        'velocity_error')}
    out['periods'] = np.zeros(n, dtype=np.int64)
    out['warmup_periods'] = np.zeros(n, dtype=np.int64)
    out['error'] = np.full(n, '', dtype=object)
    for i in range(n):
        try:
            res = _full_point(problem, r, i)
        except RuntimeError as exc:             # an integration that failed
            out['error'][i] = ' '.join(str(exc).split())
            continue
        out['full_heading_rad'][i] = res['full_heading_rad']
        out[f'full_rotation_rate_{rate}'][i] = res['full_rotation_rate']
        out[f'full_velocity_x_{vel}'][i], out[f'full_velocity_y_{vel}'][i] = res['full_velocity']
        out[f'averaged_rotation_rate_{rate}'][i] = res['averaged_rotation_rate']
        (out[f'averaged_velocity_x_{vel}'][i],
         out[f'averaged_velocity_y_{vel}'][i]) = res['averaged_velocity']
        out['rotation_rate_error'][i] = res['rotation_rate_error']
        out['velocity_error'][i] = res['velocity_error']
        out['periods'][i] = res['periods']
        out['warmup_periods'][i] = res['warmup_periods']
    return out


def compute_batch(problem: Problem, index: np.ndarray, columns: Mapping[str, np.ndarray]
                  ) -> dict[str, np.ndarray]:
    """Table rows of the points ``index`` (their varied values in ``columns``).

    Returns the columns ``point``, the varied parameters and :func:`result_columns`, one
    entry per point, in the order of ``index``.
    """
    index = np.asarray(index, dtype=np.int64)
    r = resolve(problem, columns, index)
    variant = 'printed' if problem.model == 'printed' else 'averaged'
    out: dict[str, np.ndarray] = {'point': index}
    out.update({k: np.asarray(v) for k, v in columns.items()})
    out.update(averaged_table(problem, r, variant))
    if problem.model in ('full', 'compare'):
        out.update(full_table(problem, r))
    return out

