"""Benchmark of ``bd-sweep``: points per second, scaling over workers, Dask's overhead.

Prints, each against a baseline measured in the same run:

1. averaged-model points per second, vectorized (one sweep in this process) against one
   ``bd-sim --json`` call per point (a process each, as a shell loop would do it) and against
   ``bd-sim``'s ``main`` called in this process per point (no interpreter start-up);
2. full-model points per second on a local pool of 1 and of 2 workers (the scaling), and the
   workers' CPU time per point (on a shared machine the wall-clock scaling shows the other
   load; the CPU time per point shows what the pool itself costs);
3. Dask's overhead per point: the same sweep on a ``LocalCluster`` of two worker processes
   against the local pool of two, with points so short that the overhead dominates.

The machine's load average is printed with each figure: the pool's scaling needs idle cores.

Run: ``.venv/bin/python bench/bench_sweep.py`` (``--quick`` for a smaller run).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bd_ros.sweep.run import run_sweep  # noqa: E402
from bd_ros.sweep.runner import PoolExecutor, SerialExecutor  # noqa: E402
from bd_ros.sweep.spec import parse_spec  # noqa: E402

CONFIG = REPO / 'config' / 'bd_ros.yaml'
BD_SIM = Path(sys.executable).parent / 'bd-sim'
REPEATS = 2          # alternated runs of the compared set-ups, best of each kept


def load() -> str:
    return '%.1f' % os.getloadavg()[0]


def averaged_spec(n_b: int, n_k: int):
    return parse_spec({'base': str(CONFIG), 'model': 'averaged', 'vary': {
        'forcing_b_m_s2': {'linspace': [-300, 300, n_b]},
        'stiffness_n_m': {'logspace': [1e-7, 1e-3, n_k]}}}, 'bench')


def full_spec(n: int, periods: int):
    return parse_spec({'base': {'dimensionless': {'eps': 0.05, 'delta': 0.01, 'k': 0.2,
                                                  'a': 1.0, 'b': 0.4}},
                       'model': 'full', 'vary': {'eps': {'linspace': [0.02, 0.06, n]}},
                       'duration': 2 * math.pi * periods}, 'bench')


def sweep_rate(spec, executor) -> float:
    with tempfile.TemporaryDirectory() as out:
        r = run_sweep(spec, out, executor, progress=False)
    executor.close()
    return r.computed / r.compute_s


class _ForkPool(PoolExecutor):
    """The local pool with workers forked from this process, so that their CPU time, once
    they are joined, shows in ``RUSAGE_CHILDREN`` (the forkserver's workers are not ours)."""

    def _new_pool(self):
        import concurrent.futures as cf
        import multiprocessing as mp
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context('fork'))


def pool_rate_and_cpu(spec, workers: int) -> tuple[float, float]:
    """Points per second (wall) and worker CPU seconds per point."""
    import resource
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    rate = sweep_rate(spec, _ForkPool(workers))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return rate, cpu / spec.n_points


def bd_sim_points(values, in_process: bool) -> float:
    """Points per second of one bd-sim run per point (the prediction is what a map needs)."""
    from bd_ros.cli import sim
    t0 = time.perf_counter()
    for b, k in values:
        args = ['--config', str(CONFIG), '--b', repr(b), '--stiffness', repr(k),
                '--duration', '1', '--json']
        if in_process:
            with contextlib.redirect_stdout(io.StringIO()), \
                    contextlib.redirect_stderr(io.StringIO()):
                assert sim.main(args) == 0
        else:
            subprocess.run([str(BD_SIM), *args], check=True, capture_output=True)
    return len(values) / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='smaller sweeps')
    args = ap.parse_args(argv)
    q = args.quick
    print(f'bench_sweep: {os.cpu_count()} cores, load average {load()} at the start')

    # 1. Averaged: vectorized against one bd-sim per point.
    spec = averaged_spec(100 if q else 200, 50 if q else 100)
    vec = sweep_rate(spec, SerialExecutor())
    print(f'averaged, vectorized ({spec.n_points} points, this process): {vec:.0f} points/s '
          f'[load {load()}]')
    values = [(float(b), float(k)) for b, k in zip(
        [-120.0, 80.0, 195.0, 30.0, -60.0, 150.0, -190.0, 10.0],
        [2e-6, 9.5e-6, 4e-4, 1e-7, 3e-5, 1e-6, 5e-7, 2e-4])]
    sub = bd_sim_points(values[:4 if q else 8], in_process=False)
    inproc = bd_sim_points(values * (2 if q else 5), in_process=True)
    print(f'averaged, one bd-sim process per point: {sub:.2f} points/s -> vectorized is '
          f'{vec / sub:.0f}x faster [load {load()}]')
    print(f'averaged, bd-sim main() per point in this process: {inproc:.1f} points/s -> '
          f'vectorized is {vec / inproc:.0f}x faster')

    # 2. Full model: 1 and 2 workers.
    periods = 5000 if q else 20000     # seconds of work a run: pool start-up a small part
    spec = full_spec(16 if q else 24, periods)
    # Alternated and repeated, best of each: other processes on a shared machine slow one
    # run or another, never speed one up.
    rates: dict[int, list[float]] = {1: [], 2: []}
    cpu: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(REPEATS):
        for workers in (1, 2):
            r, c = pool_rate_and_cpu(spec, workers)
            rates[workers].append(r)
            cpu[workers].append(c)
    one, two = max(rates[1]), max(rates[2])
    c1, c2 = min(cpu[1]), min(cpu[2])
    print(f'full model ({spec.n_points} points of {periods} periods), pool of 1: '
          f'{one:.2f} points/s (runs: {", ".join(f"{r:.2f}" for r in rates[1])}), worker CPU '
          f'{c1 * 1e3:.0f} ms/point [load {load()}]')
    print(f'full model, pool of 2: {two:.2f} points/s (runs: '
          f'{", ".join(f"{r:.2f}" for r in rates[2])}), worker CPU {c2 * 1e3:.0f} ms/point '
          f'-> scaling {two / one:.2f}x wall; CPU per point 2 workers / 1 worker = '
          f'{c2 / c1:.2f} (the scaling two idle cores would give: {2 * c1 / c2:.2f}x) '
          f'[load {load()}]')

    # 3. Dask overhead per point, against the local pool (short points: overhead dominates).
    import logging

    from distributed import LocalCluster

    from bd_ros.sweep.runner import DaskExecutor
    spec = full_spec(100 if q else 300, 2)
    pool_rates, dask_rates = [], []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        for _ in range(REPEATS):
            pool_rates.append(sweep_rate(spec, PoolExecutor(2)))
            dask_rates.append(sweep_rate(spec, DaskExecutor(cluster.scheduler_address)))
    pool, dask = max(pool_rates), max(dask_rates)
    per_point_ms = (1 / dask - 1 / pool) * 1e3
    print(f'short points ({spec.n_points} of 2 periods, best of {REPEATS}): pool of 2 '
          f'{pool:.0f} points/s, Dask LocalCluster of 2 {dask:.0f} points/s -> Dask overhead '
          f'{per_point_ms:.2f} ms per point [load {load()}]')
    return 0


if __name__ == '__main__':
    sys.exit(main())
