"""The closed loop in simulated time at high real-time factors: what holds, at what cost.

For each real-time factor (default 10, 100, 1000, 10000, then 2, 5 x 10^k up from the highest
that held, below any that failed, until one fails: the highest that holds) the
dynamics node (``config/bd_ros.yaml``: the averaged model, ``update_rate_hz`` 50, owning
``/clock``), the heading controller (``use_sim_time``) and the recorder run as separate
processes, with a course goal of 60 degrees (:func:`closed_loop.run_closed_loop`). Once it has
settled it measures, over at least ``--wall`` wall seconds:

* the achieved factor: ``/clock`` against the wall clock, as received by another process;
* the settling time: simulated seconds from the goal to the controller's first "settled" status
  (the measurement starts then, and at least ``--settle`` simulated seconds after the goal);
* the course error: the direction of travel over 40 simulated seconds, from the logged poses,
  against the goal (the largest over the window);
* the controller's updates per simulated second (its status messages in the log) and the rate it
  reports (``achieved_control_rate_hz``);
* the poses recorded against the node's own count of those published (``published_ticks``);
* the mean simulated time between stamps, and the CPU of each process (% of one core).

A factor "holds" when the achieved factor is within 10 % of the one asked, the course error
is within 1 degree and nothing is lost. Target: 1000x or more holds. The load average is
printed with each row (the benchmark's three nodes and its probe add about 1 to it at 1000x).

Run from the repository root with the ROS environment of the README (``AMENT_PREFIX_PATH``):
``.venv/bin/python bench/bench_real_time.py [--factors 10 100 1000] [--max-tick-rate 500]``.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'tests'))

from closed_loop import run_closed_loop  # noqa: E402
from ros_helpers import domain_id_lease  # noqa: E402

def ladder(low: float, high: float) -> list[float]:
    """The factors 1, 2, 5 x 10^k strictly between ``low`` and ``high``, ascending: where the
    highest factor that holds is searched."""
    out = [m * 10.0 ** k for k in range(0, 8) for m in (1.0, 2.0, 5.0)]
    return [f for f in out if low < f < high]


COURSE_TOLERANCE_DEG = 1.0
FACTOR_TOLERANCE = 0.1


def holds(run) -> bool:
    return (abs(run.achieved_factor / run.factor - 1.0) <= FACTOR_TOLERANCE
            and math.degrees(run.max_course_error_rad) <= COURSE_TOLERANCE_DEG
            and run.published > 0 and run.recorded == run.published)


HEADER = ('factor', 'achieved', 'settle s', 'course err deg', 'updates/sim s', 'reported Hz',
          'stamp dt s', 'recorded/published', 'CPU % dyn/ctrl/rec', 'load', 'holds')


def row(run) -> tuple[str, ...]:
    cpu = run.cpu_percent
    return (f'{run.factor:g}', f'{run.achieved_factor:.4g}', f'{run.settle_s:.0f}',
            f'{math.degrees(run.max_course_error_rad):.3f}',
            f'{run.control_updates_per_sim_s:.3g}', f'{run.reported_control_rate_hz:.3g}',
            f'{run.stamp_interval_s:.3g}', f'{run.recorded}/{run.published}',
            f'{cpu["dynamics_node"]:.0f}/{cpu["heading_controller_node"]:.0f}/'
            f'{cpu["recorder_node"]:.0f}',
            '/'.join(f'{x:.1f}' for x in run.load_average), 'yes' if holds(run) else 'NO')


def print_row(cells) -> None:
    widths = (8, 10, 8, 14, 13, 11, 10, 18, 18, 14, 5)
    print('  '.join(str(c).ljust(w) for c, w in zip(cells, widths)), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--factors', type=float, nargs='+', default=[10.0, 100.0, 1000.0, 10000.0])
    p.add_argument('--no-higher', action='store_true',
                   help='do not try factors beyond the given ones')
    p.add_argument('--wall', type=float, default=5.0, help='wall seconds measured per factor')
    p.add_argument('--settle', type=float, default=200.0,
                   help='simulated seconds from the goal to the measurement at least (and '
                        'until the controller says settled)')
    p.add_argument('--max-tick-rate', type=float, default=None,
                   help="the dynamics node's max_tick_rate_hz (default: its default)")
    p.add_argument('--temperature', type=float, default=None,
                   help="the dynamics node's temperature_k (default: the configuration's)")
    p.add_argument('--noise-step', type=float, default=None,
                   help="the dynamics node's noise_step_s (default: the configuration's)")
    args = p.parse_args(argv)
    dyn = {} if args.max_tick_rate is None else {'max_tick_rate_hz': args.max_tick_rate}
    for name, value in (('temperature_k', args.temperature), ('noise_step_s', args.noise_step)):
        if value is not None:
            dyn[name] = value
    print(f'closed loop (dynamics node + heading controller + recorder), course goal 60 deg; '
          f'max_tick_rate_hz {args.max_tick_rate or "default"}'
          + ''.join(f'; {k} {v:g}' for k, v in dyn.items() if k != 'max_tick_rate_hz'))
    print_row(HEADER)
    held, failed = [], []
    with tempfile.TemporaryDirectory(prefix='bench_real_time_') as tmp:
        def run_at(factor: float) -> bool:
            with domain_id_lease() as dom:
                run = run_closed_loop(dom, Path(tmp) / f'run{len(held) + len(failed)}',
                                      factor, settle_sim_s=args.settle,
                                      measure_wall_s=args.wall, dynamics_params=dyn)
            print_row(row(run))
            (held if holds(run) else failed).append(factor)
            return holds(run)

        for factor in args.factors:
            run_at(factor)
        # The highest that holds: up the ladder from the highest that held, below the lowest
        # that failed above it, until one fails.
        while not args.no_higher and held:
            above = [f for f in failed if f > max(held)]
            nxt = ladder(max(held), min(above) if above else math.inf)
            if not nxt or not run_at(nxt[0]) and not above:
                break
    highest = max(held) if held else None
    print(f'highest factor that holds: {highest:g}' if highest else 'no factor holds')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
