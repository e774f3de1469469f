#!/usr/bin/env python3
"""Cost of the thermal noise, and the heading controller under noise and tracking.

1. Cost per robot-tick (50 Hz ticks of simulated time, the node's) of the averaged model (a
   cell of 1 and 100 robots) and of the full model (1 robot), with the noise off and on
   (293 K, 1 ms noise grid), measured alternately in the same run; the ratio on/off is the
   figure.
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
import json
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bd_ros.config import (CONTROLLER_PARAMS, load_params_file,  # noqa: E402
                           robot_from_values, validate_values)
from bd_ros.core.cell import Cell, CellRobot  # noqa: E402
from bd_ros.core.noise import NoiseSettings  # noqa: E402
from bd_ros.core.params import RobotParams  # noqa: E402
from bd_ros.core.simulator import Simulator  # noqa: E402
from bd_ros.core.tracked_loop import run_tracked_loop  # noqa: E402
from bd_ros.core.tracker import PoseTracker, TrackerSettings  # noqa: E402
from bd_ros.nodes.heading_controller_node import make_controller  # noqa: E402

TICK_S = 0.02
FORCING = (200.0, 80.0, None)
NOISE = NoiseSettings(293.0, 0, 1e-3)
FAST = dict(excess_mass_kg=8e-11)
SHIPPED = load_params_file(str(REPO / 'config' / 'bd_ros.yaml'), 'heading_controller_node')
ROBOTS = {'shipped': (SHIPPED, 150e-6),
          'heavy': (validate_values(CONTROLLER_PARAMS, dict(FAST, goal_tolerance_m=5e-6)),
                    1e-3)}


def _time_ticks(make, ticks: int) -> float:
    sim = make()
    sim.advance(TICK_S)                 # first-call costs (compiled kernels) out of the timing
    t = time.perf_counter()
    for _ in range(ticks):
        sim.advance(TICK_S)
    return (time.perf_counter() - t) / ticks


def cost(repeat: int, ticks: int) -> list[dict]:
    robot = RobotParams()
    cases = {
        'averaged, 1 robot': (1, lambda n: Simulator(robot, 'averaged', FORCING, noise=n)),
        'averaged, cell of 100': (100, lambda n: Cell(
            [CellRobot(f'r{i}', robot) for i in range(100)], 'averaged', FORCING, noise=n)),
        'full, 1 robot': (1, lambda n: Simulator(robot, 'full', FORCING, noise=n)),
    }
    rows = []
    for name, (n_robots, make) in cases.items():
        off, on = [], []
        for _ in range(repeat):         # alternate, best of each
            off.append(_time_ticks(lambda: make(None), ticks))
            on.append(_time_ticks(lambda: make(NOISE), ticks))
        rows.append({'case': name, 'robots': n_robots,
                     'off_us_per_robot_tick': 1e6 * min(off) / n_robots,
                     'on_us_per_robot_tick': 1e6 * min(on) / n_robots,
                     'ratio': min(on) / min(off)})
    return rows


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
    rows = cost(repeat=2 if args.quick else 3, ticks=100 if args.quick else 500)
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
    print('cost of the thermal noise per robot-tick (50 Hz ticks, 1 ms noise grid, 293 K)')
    print(f'  {"case":<24}{"off us":>10}{"on us":>10}{"on/off":>9}')
    for r in rows:
        print(f'  {r["case"]:<24}{r["off_us_per_robot_tick"]:>10.1f}'
              f'{r["on_us_per_robot_tick"]:>10.1f}{r["ratio"]:>9.2f}')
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
