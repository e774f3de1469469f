"""bd-demo: the whole product, end to end, in under a minute of wall time.

Runs the single-robot scenario (:mod:`bd_ros.demo.robot`: the dynamics node, the heading
controller and the recorder as separate processes, as ``ros2 run`` would, with the shipped
configuration, in simulated time at a high real-time factor; three courses, then a goal point),
then the cell scenario (:mod:`bd_ros.demo.cell`: three robots to the corners of a triangle,
in lockstep). Each prints its table, its log and its report's plots; the exit status is
non-zero if any goal was missed.
"""
from __future__ import annotations

import datetime
import math
import sys
from pathlib import Path

from bd_ros.common import ArgumentParser
from bd_ros.demo.cell import run_cell_scenario
from bd_ros.demo.processes import find_config, ros_environment
from bd_ros.demo.robot import DEFAULT_REAL_TIME_FACTOR, RobotScenario

__all__ = ['run', 'main']


def run(args) -> int:
    """Both scenarios in the run directory, one after the other; the exit status."""
    config = Path(args.config) if args.config else find_config()
    scenario = RobotScenario.load(config)
    run_dir = Path(args.out or Path('runs') / datetime.datetime.now().strftime(
        'demo_%Y%m%d_%H%M%S')).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    status = scenario.run(run_dir, args.real_time_factor, say)
    return max(status, run_cell_scenario(run_dir, ros_environment(), say))


def main(argv=None) -> int:
    """Entry point of ``bd-demo``: 0 if every goal was reached, 1 if not or on an error, 2
    for bad flags, 130 on Ctrl-C."""
    p = ArgumentParser(prog='bd-demo', description=__doc__.splitlines()[0])
    p.add_argument('--config', help='params file (default: the installed config/bd_ros.yaml)')
    p.add_argument('--out', help='run directory (default runs/demo_<time>)')
    p.add_argument('--real-time-factor', type=float, default=DEFAULT_REAL_TIME_FACTOR,
                   help=f'simulated seconds per wall second (default '
                        f'{DEFAULT_REAL_TIME_FACTOR:g})')
    p.add_argument('--quiet', action='store_true', help='only the final table')
    args = p.parse_args(argv)
    if not (math.isfinite(args.real_time_factor) and args.real_time_factor > 0):
        p.error(f'--real-time-factor must be a positive number, got {args.real_time_factor:g}')
    try:
        return run(args)
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f'bd-demo: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
