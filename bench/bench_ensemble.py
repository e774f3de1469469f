"""Benchmark: ensemble steering of N = 2..5 robots of distinct builds to seeded random goals.

For each N and seed, robots of distinct radii and springs (the shipped robot of
config/bd_ros.yaml as the base build) start 50 um apart and get goals drawn uniformly within
300 um of the origin. The plant is the core's averaged :class:`~bd_ros.core.world.simulator.Simulator`,
one per robot, all given the one commanded forcing; the planner is the core's
:class:`~bd_ros.core.control.ensemble.EnsemblePlanner` (the logic a cell controller node wraps), called
every control period of simulated time. Printed per N: success rate (every robot within the
goal tolerance), final errors, simulated time to all goals, time with some robot in the
rotating regime, wall time per planner call; and the baseline: the single-robot
:class:`~bd_ros.core.control.controller.HeadingController` steering one robot at a time to its goal
through the same shared forcing (how far from their goals all robots end up).

Run: ``python bench/bench_ensemble.py [--seeds 3] [--min-robots 2] [--max-robots 5]
[--period 2]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bd_ros.config import load_params_file, robot_from_values  # noqa: E402
from bd_ros.core.control.controller import HeadingController  # noqa: E402
from bd_ros.core.control.ensemble import EnsemblePlanner  # noqa: E402
from bd_ros.core.control.ensemble_response import ModelRobot  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402
from bd_ros.core.control.steering import Steering, SteeringBounds  # noqa: E402

UM = 1e-6
BOUNDS = SteeringBounds(max_amplitude_m_s2=300.0, min_stiffness_n_m=1e-7,
                        max_stiffness_n_m=1e-4)
TOLERANCE_M = 5 * UM
#: Distinct builds: sphere radii [um] (mean radius kept) and stiffness_scale.
BUILDS = [(26, 14, 1.0), (24, 16, 2.0), (28, 12, 0.5), (25, 15, 1.4), (27, 13, 0.7)]
T_MAX_S = 8000.0


def cell(n: int) -> list[ModelRobot]:
    base = robot_from_values(load_params_file(str(ROOT / 'config' / 'bd_ros.yaml')))
    return [ModelRobot(dataclasses.replace(base, radius1_m=r1 * UM, radius2_m=r2 * UM), k)
            for r1, r2, k in BUILDS[:n]]


def scenario(n: int, seed: int):
    rng = np.random.default_rng(seed)
    starts = [(50 * UM * i, 0.0, float(rng.uniform(-math.pi, math.pi))) for i in range(n)]
    r = 300 * UM * np.sqrt(rng.uniform(0, 1, n))
    ang = rng.uniform(-math.pi, math.pi, n)
    goals = [(float(x), float(y)) for x, y in zip(r * np.cos(ang), r * np.sin(ang))]
    return starts, goals


def plants(robots, starts):
    return [Simulator(r.params, forcing=(0.0, 0.0, r.params.stiffness_n_m), pose=p)
            for r, p in zip(robots, starts)]


def apply(robots, sims, forcing, dt):
    a, b, s = forcing
    for r, sim in zip(robots, sims):
        sim.set_forcing(a, b, s * r.stiffness_scale)
        sim.advance(dt)


def run_ensemble(robots, starts, goals, period):
    planner = EnsemblePlanner(robots, BOUNDS, goal_tolerance_m=TOLERANCE_M,
                              control_period_s=period)
    sims = plants(robots, starts)
    t, rotating, walls = 0.0, 0.0, []
    while True:
        w0 = time.perf_counter()
        cmd = planner.update(t, [s.pose for s in sims], goals)
        walls.append(time.perf_counter() - w0)
        if cmd.status['mode'] not in ('planning', 'waiting') or t >= T_MAX_S:
            break
        if any(r['regime'] == 'rotating' for r in cmd.status['robots']):
            rotating += period
        apply(robots, sims, cmd.forcing, period)
        t += period
    err = np.hypot(*(np.array([s.pose[:2] for s in sims]) - np.array(goals)).T)
    return {'ok': cmd.status['mode'] == 'reached', 'err': err, 't': t, 'rot': rotating,
            'walls': walls,
            'mode': cmd.status['mode'], 'reason': cmd.status['reason']}


def run_baseline(robots, starts, goals, period):
    """One robot at a time with the single-robot heading controller (its exact model)."""
    sims = plants(robots, starts)
    t = 0.0
    for i, r in enumerate(robots):
        # Robot i's own spring is stiffness_scale times the cell's command.
        k = r.stiffness_scale
        own = SteeringBounds(BOUNDS.max_amplitude_m_s2, BOUNDS.min_stiffness_n_m * k,
                             BOUNDS.max_stiffness_n_m * k)
        ctl = HeadingController(Steering(r.params, own), period, goal_tolerance_m=TOLERANCE_M)
        ctl.set_goal_pose(*goals[i])
        t_end = t + T_MAX_S / len(robots)
        while t < t_end and not ctl.arrived:
            x, y, yaw = sims[i].pose
            ctl.add_pose(t, x, y, yaw)
            out = ctl.update(t)
            a, b, st = (out.forcing if out.forcing is not None
                        else (0.0, 0.0, own.min_stiffness_n_m))
            apply(robots, sims, (a, b, st / k), period)
            t += period
    err = np.hypot(*(np.array([s.pose[:2] for s in sims]) - np.array(goals)).T)
    return {'err': err, 't': t}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=3)
    ap.add_argument('--max-robots', type=int, default=5)
    ap.add_argument('--period', type=float, default=2.0, help='control period [s]')
    ap.add_argument('--min-robots', type=int, default=2)
    args = ap.parse_args(argv)
    print(f'goal tolerance {TOLERANCE_M / UM:g} um, control period {args.period:g} s, '
          f'|a|,|b| <= {BOUNDS.max_amplitude_m_s2:g} m/s^2, stiffness '
          f'{BOUNDS.min_stiffness_n_m:g}..{BOUNDS.max_stiffness_n_m:g} N/m, '
          f'{args.seeds} seeds per N, at most {T_MAX_S:g} s simulated')
    print(f"{'N':>2} {'success':>8} {'err med/max um':>15} {'t goals s':>10} "
          f"{'rotating s':>10} {'plan ms mean/p95/max':>21} | {'baseline err med/max um':>24} "
          f"{'t s':>7}")
    for n in range(args.min_robots, args.max_robots + 1):
        robots = cell(n)
        res, base = [], []
        for seed in range(args.seeds):
            starts, goals = scenario(n, 1000 * n + seed)
            res.append(run_ensemble(robots, starts, goals, args.period))
            base.append(run_baseline(robots, starts, goals, args.period))
        errs = np.concatenate([r['err'] for r in res]) / UM
        berrs = np.concatenate([b['err'] for b in base]) / UM
        ok = [r for r in res if r['ok']]
        walls = np.concatenate([r['walls'] for r in res])
        t_ok = np.mean([r['t'] for r in ok]) if ok else math.nan
        print(f"{n:>2} {len(ok):>4}/{len(res):<3} {np.median(errs):>7.1f}/{errs.max():<7.1f} "
              f"{t_ok:>10.0f} {np.mean([r['rot'] for r in res]):>10.0f} "
              f"{1e3 * np.mean(walls):>7.1f}/{1e3 * np.percentile(walls, 95):.0f}/"
              f"{1e3 * walls.max():<8.0f} | "
              f"{np.median(berrs):>11.1f}/{berrs.max():<12.1f} "
              f"{np.mean([b['t'] for b in base]):>7.0f}")
        for r in res:
            if not r['ok']:
                print(f"     miss: mode {r['mode']}, errors {np.round(r['err'] / UM, 1)} um, "
                      f"after {r['t']:.0f} s; {r['reason'][:160]}")


if __name__ == '__main__':
    main()
