#!/usr/bin/env python3
"""Cost of the thermal noise, and the heading controller under noise and tracking.

1. Cost per robot-tick (50 Hz ticks of simulated time, the node's) of the averaged model (a
   cell of 1 and 100 robots) and of the full model (1 robot), with the noise off and on
   (293 K, 1 ms noise grid), measured alternately in the same run; the ratio on/off is the
   figure.
2. The heading controller closed on a tracked pose (core.tracked_loop; a robot at tens of
   um/s, room temperature unless said): the course error of the displacement over a 100 s
   window after 50 s of settling, and the time to reach a goal point 1 mm away, against the
   tracker's position noise and frame rate (50 ms latency).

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

from bd_ros.config import CONTROLLER_PARAMS, validate_values  # noqa: E402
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


def controller(position_noise_m: float, rate_hz: float, temperature_k: float = 293.0,
               drift_fraction: float = 0.0) -> dict:
    course = math.radians(30.0)
    out = {'position_noise_m': position_noise_m, 'tracking_rate_hz': rate_hz,
           'temperature_k': temperature_k, 'drift_fraction': drift_fraction}
    for goal in ('course', 'pose'):
        ctl = make_controller(validate_values(CONTROLLER_PARAMS, dict(FAST,
                                                                      goal_tolerance_m=5e-6)))
        speed = ctl.steering.for_course(course).speed_m_s
        flow = (-math.sin(course) * drift_fraction * speed,
                math.cos(course) * drift_fraction * speed)
        sim = Simulator(RobotParams(**FAST), 'averaged', (0.0, 0.0, None),
                        noise=NoiseSettings(temperature_k, 1, 5e-3, flow))
        tracker = PoseTracker(TrackerSettings(rate_hz, position_noise_m, 0.0, 0.05, 0.0), 1)
        if goal == 'course':
            ctl.set_course_goal(course)
            path = run_tracked_loop(ctl, sim, tracker, 150.0, max(1, round(rate_hz / 10)))
            a, b = path[path[:, 0].searchsorted(50.0)], path[-1]
            c = math.atan2(b[2] - a[2], b[1] - a[1])
            out['course_error_deg'] = abs(math.degrees(math.remainder(c - course, 2 * math.pi)))
        else:
            gx, gy = 1e-3 * math.cos(course), 1e-3 * math.sin(course)
            ctl.set_goal_pose(gx, gy)
            path = run_tracked_loop(ctl, sim, tracker, 120.0, max(1, round(rate_hz / 10)))
            d = ((path[:, 1] - gx) ** 2 + (path[:, 2] - gy) ** 2) ** 0.5
            hit = (d <= 5e-6).nonzero()[0]
            out['time_to_goal_s'] = float(path[hit[0], 0]) if hit.size else math.inf
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer ticks and cases')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    rows = cost(repeat=2 if args.quick else 3, ticks=100 if args.quick else 500)
    settings = [(1e-6, 30.0), (1e-6, 10.0), (5e-6, 30.0)] if args.quick else [
        (0.0, 30.0), (1e-6, 30.0), (1e-6, 10.0), (1e-6, 100.0), (5e-6, 30.0), (2e-5, 30.0)]
    loops = [controller(s, r) for s, r in settings]
    loops.append(controller(1e-6, 30.0, drift_fraction=0.2))
    if args.json:
        print(json.dumps({'cost': rows, 'controller': loops}, indent=2))
        return 0
    print('cost of the thermal noise per robot-tick (50 Hz ticks, 1 ms noise grid, 293 K)')
    print(f'  {"case":<24}{"off us":>10}{"on us":>10}{"on/off":>9}')
    for r in rows:
        print(f'  {r["case"]:<24}{r["off_us_per_robot_tick"]:>10.1f}'
              f'{r["on_us_per_robot_tick"]:>10.1f}{r["ratio"]:>9.2f}')
    print('\nheading controller on a tracked pose (course 30 deg, 50 ms latency)')
    print(f'  {"noise um":>9}{"rate Hz":>9}{"drift":>7}{"course err deg":>16}'
          f'{"to goal s":>11}')
    for c in loops:
        print(f'  {c["position_noise_m"] * 1e6:>9.3g}{c["tracking_rate_hz"]:>9.3g}'
              f'{c["drift_fraction"]:>7.2f}{c["course_error_deg"]:>16.3f}'
              f'{c["time_to_goal_s"]:>11.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
