"""``bd-sweep``: steering maps and validity maps over many parameter values.

``bd-sweep SPEC.yaml --out DIR [--workers N] [--scheduler ADDRESS]``

Reads a sweep specification (format in docs/sweep.md), checks every point, computes the points
not yet stored in ``DIR`` (the averaged models vectorized over points, the full model one run a
point), on a local process pool or a running Dask cluster, and writes ``DIR/results.parquet``,
``DIR/sweep.json`` and one PNG per ``plot`` entry. Interrupted (Ctrl-C, a killed process), the
same command goes on where it stopped.

Exit status: 0; 2 for a bad spec or option (one line on stderr naming the key); 1 when the
sweep cannot run (a Dask scheduler out of reach, a pool that keeps dying); 130 interrupted.
"""
from __future__ import annotations

import sys
from typing import Sequence

from bd_ros.common import ArgumentParser, one_line

PROG = 'bd-sweep'

_EPILOG = """\
spec (YAML):
  base: config/bd_ros.yaml      # a params file (its dynamics_node section), or
  # base: {dimensionless: {eps: 0.05, delta: 0.01, alpha: 1, R1: 1.3, R2: 0.7, k: 0.2,
  #                        a: 1, b: 0.4}}
  model: averaged               # averaged | printed | full | compare (full against averaged)
  vary:                         # dynamics_node parameter names (or the dimensionless groups)
    stiffness_n_m: {logspace: [1.0e-7, 1.0e-4, 40]}
    forcing_b_m_s2: {linspace: [-300, 300, 61]}
    radius1_m: [2.0e-5, 2.6e-5]  # or {random: {low: .., high: .., n: .., seed: ..}}
  duration_s: 600               # full-model runs (duration: in 1/omega, dimensionless base)
  plot:
    - {x: forcing_b_m_s2, y: stiffness_n_m, value: [course_rad, speed_m_s]}

without --scheduler: a local pool of --workers processes (1: in this process).
with --scheduler tcp://host:8786: a running Dask cluster (`dask scheduler`, `dask worker`,
or dask-jobqueue on SLURM); its workers need bd_ros installed.
"""


def build_parser() -> ArgumentParser:
    import argparse
    ap = ArgumentParser(prog=PROG, description='Steering maps and validity maps of the '
                        'BD-robot over many parameter values.', epilog=_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('spec', help='sweep specification (YAML)')
    ap.add_argument('--out', required=True, metavar='DIR',
                    help='output directory (results.parquet, sweep.json, PNGs, parts/)')
    ap.add_argument('--workers', type=int, metavar='N',
                    help='local pool size (default: every core; 1 runs in this process)')
    ap.add_argument('--scheduler', metavar='ADDRESS',
                    help='Dask scheduler address (tcp://host:8786) instead of a local pool')
    ap.add_argument('--quiet', action='store_true', help='no progress bar')
    return ap


def _executor(args):
    from bd_ros.sweep.runner import (DaskExecutor, PoolExecutor, SerialExecutor,
                                     default_workers)
    if args.scheduler:
        if args.workers is not None:
            raise ValueError('--workers sizes the local pool: with --scheduler the '
                             'cluster has its own workers')
        return DaskExecutor(args.scheduler)
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f'--workers must be >= 1, got {workers}')
    return SerialExecutor() if workers == 1 else PoolExecutor(workers)


def _run(argv: Sequence[str] | None) -> int:
    from bd_ros.sweep.evaluate import PointError
    from bd_ros.sweep.run import run_sweep
    from bd_ros.sweep.spec import load_spec

    args = build_parser().parse_args(argv)
    spec = load_spec(args.spec)
    executor = _executor(args)
    try:
        out = run_sweep(spec, args.out, executor, progress=not args.quiet)
    except PointError as exc:
        raise ValueError(f'{args.spec}: vary: {exc}') from None
    finally:
        executor.close()
    where = f'on {executor.name}' + (f' ({executor.workers} workers)'
                                     if executor.name != 'serial' else '')
    print(f'{PROG}: {out.n_points} points ({out.computed} computed {where}, {out.reused} '
          f'already stored) -> {out.results}', file=sys.stderr)
    for p in out.plots:
        print(f'{PROG}: plot {p}', file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bd-sweep``: 0; 2 for bad input (one line on stderr); 1 if the sweep
    cannot run; 130 interrupted."""
    try:
        return _run(argv)
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted: the finished points are stored; the same command '
              f'resumes', file=sys.stderr)
        return 130
    except ValueError as exc:         # bad spec, point, option or output directory
        print(f'{PROG}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:     # no scheduler, a pool that keeps dying
        print(f'{PROG}: error: {one_line(exc)}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
