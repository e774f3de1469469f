#!/usr/bin/env python3
"""Cost of the thermal noise, and the heading controller under noise and tracking.

1. Cost of the noise: simulated seconds per wall second (and wall us per robot-tick) of the
   averaged model (1 robot, the compiled path and the plain-Python fallback; a cell of 100)
   and of the full model (1 robot), the noise off and on (293 K, noise grids of 1, 20 and
   50 ms; 1 ms only for the full model), in ticks of 0.02 s (50 Hz) and of 20 s (the dynamics
   node's tick at 10000x real time, 500 ticks per wall second), measured alternately in the
   same run, best of the repeats.
2. The heading controller closed on a tracked pose (core.tracked_loop; room temperature
   unless said), for the shipped robot (config/bd_ros.yaml's heading_controller_node
   section, 0.66 um/s) and one ten times heavier (6.5 um/s): the course error of the true
   displacement over a 100 s window after 50 s of settling (100 s with a cross flow), and
   the time to reach a goal point (150 um away for the shipped robot, 1 mm for the heavy
   one) with the true distance when it said arrived, against the tracker's position noise
   and frame rate (50 ms latency), for a few seeds.

Usage: ``python bench/bench_noise.py [--quick] [--json]``
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bd_ros.config import (CONTROLLER_PARAMS, load_params_file,  # noqa: E402
                           robot_from_values, validate_values)
from bd_ros.core.world.cell import Cell, CellRobot  # noqa: E402
from bd_ros.core.model.noise import NoiseSettings  # noqa: E402
from bd_ros.core.model.params import RobotParams  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402
from bd_ros.core.loops.tracked_loop import run_tracked_loop  # noqa: E402
from bd_ros.core.world.tracker import PoseTracker, TrackerSettings  # noqa: E402
from bd_ros.nodes.heading_controller_node import make_controller  # noqa: E402

TICK_S = 0.02
FORCING = (200.0, 80.0, None)
FAST = dict(excess_mass_kg=8e-11)
COST_TICKS_S = (0.02, 20.0)           # 50 Hz; the node's tick at 10000x, 500 ticks a second
COST_STEPS_S = (1e-3, 0.02, 0.05)     # noise grids measured (the full model: the first)
SHIPPED = load_params_file(str(REPO / 'config' / 'bd_ros.yaml'), 'heading_controller_node')
ROBOTS = {'shipped': (SHIPPED, 150e-6),
          'heavy': (validate_values(CONTROLLER_PARAMS, dict(FAST, goal_tolerance_m=5e-6)),
                    1e-3)}


def _time_ticks(make, tick_s: float, wall_s: float) -> float:
    """Wall seconds per tick of ``tick_s``, over about ``wall_s`` wall seconds."""
    sim = make()
    sim.advance(tick_s)                 # first-call costs (compiled kernels) out of the timing
    ticks, t0 = 0, time.perf_counter()
    while True:
        sim.advance(tick_s)
        ticks += 1
        el = time.perf_counter() - t0
        if el >= wall_s:
            return el / ticks


@contextlib.contextmanager
def _plain_python():
    """The averaged noisy path as it runs without numba (the kernels' plain-Python code)."""
    from bd_ros.core.model import _kernels
    from bd_ros.core.world import cell
    saved = (_kernels.HAVE_NUMBA, cell.grid_pieces)
    _kernels.HAVE_NUMBA = False
    cell.grid_pieces = getattr(_kernels.grid_pieces, 'py_func', _kernels.grid_pieces)
    try:
        yield
    finally:
        _kernels.HAVE_NUMBA, cell.grid_pieces = saved


def cost(repeat: int, wall_s: float) -> list[dict]:
    robot = RobotParams()
    plain = _plain_python
    compiled = contextlib.nullcontext
    cases = {
        'averaged, 1 robot': (1, compiled, COST_STEPS_S,
                              lambda n: Simulator(robot, 'averaged', FORCING, noise=n)),
        'averaged, 1, plain Python': (1, plain, COST_STEPS_S,
                                      lambda n: Simulator(robot, 'averaged', FORCING, noise=n)),
        'averaged, cell of 100': (100, compiled, COST_STEPS_S, lambda n: Cell(
            [CellRobot(f'r{i}', robot) for i in range(100)], 'averaged', FORCING, noise=n)),
        'full, 1 robot': (1, compiled, COST_STEPS_S[:1],
                          lambda n: Simulator(robot, 'full', FORCING, noise=n)),
    }
    rows = []
    for name, (n_robots, mode, steps, make) in cases.items():
        ticks = COST_TICKS_S[:1] if name.startswith('full') else COST_TICKS_S
        for tick_s in ticks:
            noises = [None] + [NoiseSettings(293.0, 0, h) for h in steps]
            best = [math.inf] * len(noises)
            with mode():
                for _ in range(repeat):         # alternate, best of each
                    for k, noise in enumerate(noises):
                        best[k] = min(best[k], _time_ticks(lambda: make(noise), tick_s,
                                                           wall_s))
            for noise, per_tick in zip(noises, best):
                rows.append({'case': name, 'robots': n_robots, 'tick_s': tick_s,
                             'noise_step_s': None if noise is None else noise.step_s,
                             'us_per_robot_tick': 1e6 * per_tick / n_robots,
                             'sim_s_per_wall_s': tick_s / per_tick,
                             'on_off_ratio': per_tick / best[0]})
    return rows


def print_cost(rows: list[dict]) -> None:
    print('cost of the thermal noise (293 K): simulated s per wall s of the whole case, and wall '
          'us per robot-tick')
    print(f'  {"case":<27}{"tick s":>7}{"noise grid":>11}{"sim s/wall s":>14}'
          f'{"us/robot-tick":>15}{"on/off":>8}')
    for r in rows:
        grid = 'off' if r['noise_step_s'] is None else f'{r["noise_step_s"] * 1e3:g} ms'
        print(f'  {r["case"]:<27}{r["tick_s"]:>7g}{grid:>11}{r["sim_s_per_wall_s"]:>14.4g}'
              f'{r["us_per_robot_tick"]:>15.4g}{r["on_off_ratio"]:>8.2f}')


def controller(robot: str, position_noise_m: float, rate_hz: float, seed: int,
               temperature_k: float = 293.0, drift_fraction: float = 0.0) -> dict:
    values, goal_m = ROBOTS[robot]
    course = math.radians(30.0)
    out = {'robot': robot, 'position_noise_m': position_noise_m, 'tracking_rate_hz': rate_hz,
           'temperature_k': temperature_k, 'drift_fraction': drift_fraction, 'seed': seed}
    settle = 100.0 if drift_fraction else 50.0
    for goal in ('course', 'pose'):
        ctl = make_controller(values)
        speed = ctl.steering.for_course(course).speed_m_s
        flow = (-math.sin(course) * drift_fraction * speed,
                math.cos(course) * drift_fraction * speed)
        sim = Simulator(robot_from_values(values), 'averaged', (0.0, 0.0, None),
                        noise=NoiseSettings(temperature_k, seed, 1e-2, flow))
        tracker = PoseTracker(TrackerSettings(rate_hz, position_noise_m, 0.0, 0.05, 0.0), seed)
        every = max(1, round(rate_hz / 10))
        if goal == 'course':
            ctl.set_course_goal(course)
            path = run_tracked_loop(ctl, sim, tracker, settle + 100.0, every)
            a, b = path[path[:, 0].searchsorted(settle)], path[-1]
            c = math.atan2(b[2] - a[2], b[1] - a[1])
            out['course_error_deg'] = math.degrees(math.remainder(c - course, 2 * math.pi))
        else:
            gx, gy = goal_m * math.cos(course), goal_m * math.sin(course)
            ctl.set_goal_pose(gx, gy)
            arrival: list[float] = []
            path = run_tracked_loop(
                ctl, sim, tracker, 1.6 * goal_m / speed + 40.0, every,
                on_update=lambda t, o: arrival.append(t)
                if o.status['arrived'] and not arrival else None)
            if arrival:
                i = path[:, 0].searchsorted(arrival[0] - 1e-9)
                out['time_to_goal_s'] = arrival[0]
                out['distance_at_arrival_m'] = math.hypot(path[i, 1] - gx, path[i, 2] - gy)
            else:
                out['time_to_goal_s'] = out['distance_at_arrival_m'] = math.inf
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer ticks and cases')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    rows = cost(repeat=2 if args.quick else 3, wall_s=0.2 if args.quick else 1.0)
    settings = [(1e-6, 30.0, 0.0), (1e-6, 30.0, -0.2)] if args.quick else [
        (0.0, 30.0, 0.0), (1e-6, 30.0, 0.0), (1e-6, 10.0, 0.0), (1e-6, 100.0, 0.0),
        (5e-6, 30.0, 0.0), (1e-6, 30.0, 0.2), (1e-6, 30.0, -0.2)]
    seeds = (1, 2) if args.quick else (1, 2, 3)
    loops = [controller('shipped', s, r, seed, drift_fraction=f)
             for s, r, f in settings for seed in seeds]
    loops += [controller('heavy', 1e-6, 30.0, seed, drift_fraction=f)
              for f in (0.0, 0.2) for seed in seeds[:1]]
    if args.json:
        print(json.dumps({'cost': rows, 'controller': loops}, indent=2))
        return 0
    print_cost(rows)
    print('\nheading controller on a tracked pose (course 30 deg, 50 ms latency, 293 K)')
    print(f'  {"robot":<9}{"noise um":>9}{"rate Hz":>9}{"flow":>7}{"seed":>6}'
          f'{"course err deg":>16}{"to goal s":>11}{"at arrival um":>15}')
    for c in loops:
        print(f'  {c["robot"]:<9}{c["position_noise_m"] * 1e6:>9.3g}'
              f'{c["tracking_rate_hz"]:>9.3g}{c["drift_fraction"]:>7.2f}{c["seed"]:>6}'
              f'{c["course_error_deg"]:>16.3f}{c["time_to_goal_s"]:>11.1f}'
              f'{c["distance_at_arrival_m"] * 1e6:>15.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
