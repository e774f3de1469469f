"""Benchmark: settling of the heading controller over a sweep of course goals.

For 36 courses (every 10 degrees, offset by 5 degrees so that none is degenerate) from a fixed
start, the time until the measured direction of travel stays within 1 degree of the goal, in
units of a time constant: the one the controller reports for the state it chose (from its own
model), and the plant's own (:func:`test_controller.plant_time_constant`: the plant's averaged
model at the state an exact inversion chooses, independent of the controller). Feedforward only (the inverted forcing,
held) against the closed loop, with the controller's model equal to the plant and with its
parameters 20% off. The plant is the core's :class:`~bd_ros.core.world.simulator.Simulator` (the engine
of the dynamics node), the controller the core's :class:`~bd_ros.core.control.controller.HeadingController`
(the logic of the heading controller node), so no DDS is involved and the numbers are exact.

Run: ``python bench/bench_heading_controller.py [--model averaged|full] [--courses N]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'tests'))

from bd_ros.core.model.angles import wrap_angle  # noqa: E402
from bd_ros.core.control.controller import HeadingController  # noqa: E402
from bd_ros.core.model.params import RobotParams  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402
from bd_ros.core.control.steering import Steering, SteeringBounds  # noqa: E402
from ros_helpers import harmonic_trend  # noqa: E402
from test_controller import plant_time_constant  # noqa: E402

#: The 20% mismatches: the controller believes the plant's parameters times these. ``slow``
#: makes the model turn slower than the plant, ``fast`` faster.
MISMATCH = {'viscosity_pa_s': 1.2, 'excess_mass_kg': 0.8, 'radius1_m': 1.2}
MISMATCHES = {'slow': MISMATCH,
              'fast': {'viscosity_pa_s': 0.8, 'excess_mass_kg': 1.2, 'radius2_m': 1.2}}


def mismatched(robot: RobotParams, factors: dict[str, float] = MISMATCH) -> RobotParams:
    return dataclasses.replace(robot, **{k: getattr(robot, k) * f for k, f in factors.items()})


def default_bounds() -> SteeringBounds:
    return SteeringBounds(max_amplitude_m_s2=300.0, min_stiffness_n_m=1e-8,
                          max_stiffness_n_m=1e-3)


def trend_velocity(t, xy, omega):
    """Mean velocity of positions ``xy`` (shape (m, 2)) at times ``t``, the full model's
    wobble at ``omega`` fitted out."""
    return harmonic_trend(t, xy, omega)[1]


def measured_course(ts, xy, t_end, span, omega):
    """Direction of travel over ``[t_end - span, t_end]``."""
    i1 = int(np.searchsorted(ts, t_end, side='right'))
    i0 = int(np.searchsorted(ts, t_end - span, side='left'))
    if i1 - i0 < 3:
        return math.nan
    v = trend_velocity(ts[i0:i1], xy[i0:i1], omega)
    return math.atan2(v[1], v[0])


def run_goal(plant: RobotParams, model_robot: RobotParams, course: float, *,
             model: str = 'averaged', start_heading: float = 0.0, feedback: bool = True,
             duration_tau: float = 8.0, control_period_s: float = 0.1,
             sample_period_s: float | None = None, bounds: SteeringBounds | None = None,
             tolerance_rad: float = math.radians(1.0), jitter: float = 0.0,
             seed: int = 0) -> dict:
    """Drive a course goal from rest at ``start_heading``; return settle time and errors.

    Poses are sampled every ``sample_period_s`` (times jittered by up to ``jitter`` of it, as
    the dynamics node's ticks are when its clock steps unevenly) and the controller updated
    every ``control_period_s``.
    """
    rng = np.random.default_rng(seed)
    steering = Steering(model_robot, bounds or default_bounds())
    ctl = HeadingController(steering, control_period_s, feedback=feedback)
    ctl.set_course_goal(course)
    sol = steering.for_course(course, start_heading)
    tau = sol.time_constant_s
    sim = Simulator(plant, model, forcing=sol.forcing, pose=(0.0, 0.0, start_heading))
    t_end = duration_tau * tau
    if sample_period_s is None:   # the full model wobbles at the forcing frequency: sample it
        sample_period_s = control_period_s if model != 'full' else 0.02
    n_sub = max(1, round(control_period_s / sample_period_s))
    ts, xs, ys = [], [], []
    t = 0.0
    while t < t_end:
        for _ in range(n_sub):
            x, y, yaw = sim.pose
            ctl.add_pose(sim.time_s, x, y, yaw)
            ts.append(sim.time_s)
            xs.append(x)
            ys.append(y)
            sim.advance(control_period_s / n_sub * (1 + jitter * rng.uniform(-1, 1)))
        t = sim.time_s
        out = ctl.update(t)
        if out.forcing is not None:
            sim.set_forcing(*out.forcing)
    ts, xs, ys = np.array(ts), np.array(xs), np.array(ys)
    # Measured course on a grid of window ends; the window is a fifth of the time constant
    # (at least 40 forcing periods, to average the full model's wobble out).
    period = 2 * math.pi / plant.omega_rad_s
    span = max(0.2 * tau, 40 * period)
    xy = np.column_stack([xs, ys])
    ends = np.arange(span, ts[-1], min(span / 4, tau / 20))
    err = np.array([abs(wrap_angle(measured_course(ts, xy, te, span, plant.omega_rad_s)
                                   - course)) for te in ends])
    outside = np.flatnonzero(err > tolerance_rad)
    if outside.size == 0:
        settle = ends[0] - span / 2
    elif outside[-1] == len(ends) - 1:
        settle = math.inf
    else:
        # Window centre: the time the measured direction refers to.
        settle = ends[outside[-1] + 1] - span / 2
    plant_tau = plant_time_constant(plant, bounds or default_bounds(), 'course', course)
    return {'course': course, 'tau_s': tau, 'settle_s': settle, 'settle_tau': settle / tau,
            'settle_plant_tau': settle / plant_tau,
            'final_error_deg': math.degrees(err[-1]), 'feasible': sol.feasible}


def sweep(plant, model_robot, courses, **kw):
    return [run_goal(plant, model_robot, c, **kw) for c in courses]


def summary(rows, key: str = 'settle_tau') -> str:
    s = np.array([r[key] for r in rows])
    fin = s[np.isfinite(s)]
    n_fail = int(np.sum(~np.isfinite(s)))
    med = np.median(s) if s.size else math.nan
    worst = np.max(s) if s.size else math.nan
    return (f'median {med:6.2f}, worst {worst:6.2f}, never settled {n_fail}/{len(s)}'
            + (f' (of those that settle: median {np.median(fin):.2f}, worst {fin.max():.2f})'
               if n_fail and fin.size else ''))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--model', choices=('averaged', 'full'), default='averaged')
    ap.add_argument('--courses', type=int, default=36)
    ap.add_argument('--start-heading-deg', type=float, default=0.0)
    ap.add_argument('--duration-tau', type=float, default=7.0)
    ap.add_argument('--cases', nargs='*', default=None,
                    help='subset of: ff-exact cl-exact ff-slow cl-slow ff-fast cl-fast')
    args = ap.parse_args(argv)
    robot = RobotParams()
    courses = [wrap_angle(math.radians(5 + 360 * i / args.courses))
               for i in range(args.courses)]
    start = math.radians(args.start_heading_deg)
    print(f'plant: default robot, {args.model} model; {len(courses)} courses from 5 deg, start '
          f'heading {args.start_heading_deg:g} deg; settle: measured travel direction stays '
          f'within 1 deg; time in units of the time constant the controller reports '
          f'(its model) and of the plant\'s own')
    cases = {'ff-exact': ('feedforward only, exact model', robot, False),
             'cl-exact': ('closed loop, exact model', robot, True)}
    for name, factors in MISMATCHES.items():
        cases[f'ff-{name}'] = (f'feedforward only, 20% mismatch ({name})',
                               mismatched(robot, factors), False)
        cases[f'cl-{name}'] = (f'closed loop, 20% mismatch ({name})',
                               mismatched(robot, factors), True)
    for key in args.cases or list(cases):
        name, model_robot, fb = cases[key]
        t0 = time.perf_counter()
        rows = sweep(robot, model_robot, courses, model=args.model, feedback=fb,
                     start_heading=start, duration_tau=args.duration_tau)
        print(f'{name:42s} controller tau: {summary(rows)}\n{"":42s} plant tau:      '
              f'{summary(rows, "settle_plant_tau")}   [{time.perf_counter() - t0:.0f} s]',
              flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
