"""One sweep from spec to ``DIR``: check every point, compute what is missing, merge, plot.

:func:`run_sweep` is what ``bd-sweep`` does, usable from Python (the benchmark and the tests
call it with their own executors):

1. every point is built in the core's terms before anything is computed, so a value the core
   rejects stops the sweep at once, naming the point (:class:`~bd_ros.sweep.evaluate.
   PointError`);
2. the points not yet in ``DIR/parts`` are cut into batches and run on the executor, each
   finished batch stored as it arrives;
3. ``DIR/results.parquet`` (every point, in point order), ``DIR/sweep.json`` (spec, versions,
   timings) and one PNG per plot entry are written.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from .evaluate import Problem, resolve, result_columns
from .runner import default_batch_size, make_batches
from .spec import SweepSpec
from .store import ResultStore

__all__ = ['run_sweep', 'SweepOutcome', 'problem_of']


@dataclass
class SweepOutcome:
    """What a run did: points in all, computed by this run, found stored; files written."""

    n_points: int
    computed: int
    reused: int
    results: str
    summary: str
    plots: list[str]
    compute_s: float


def problem_of(spec: SweepSpec) -> Problem:
    return Problem(mode=spec.mode, base=dict(spec.base_values), model=spec.model,
                   duration=spec.duration)


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {'python': platform.python_version()}
    for name in ('bd_ros', 'numpy', 'scipy', 'pyarrow', 'dask', 'distributed', 'numba',
                 'matplotlib'):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _column_units(spec: SweepSpec) -> dict[str, str]:
    """Units of the result columns, for sweep.json."""
    si = spec.mode == 'si'
    u = {'heading_rad': 'rad in [0, pi)', 'course_rad': 'rad', 'full_heading_rad': 'rad'}
    for c in result_columns(spec.mode, spec.model):
        if c.endswith('_m_s'):
            u[c] = 'm/s'
        elif c.endswith('_rad_s'):
            u[c] = 'rad/s'
        elif c.endswith('_s'):
            u[c] = 's'
        elif c.endswith('_L_omega') or c == 'speed':
            u[c] = 'L*omega'
        elif c.endswith('_rad_per_time'):
            u[c] = 'rad per 1/omega'
        elif c == 'time_constant':
            u[c] = '1/omega'
        elif c.endswith('_error'):
            u[c] = 'relative'
    if not si:
        u['duration'] = '1/omega'
    return u


def run_sweep(spec: SweepSpec, out_dir: str, executor, progress: bool = True
              ) -> SweepOutcome:
    """Run ``spec`` into ``out_dir`` on ``executor`` (see :mod:`bd_ros.sweep.runner`).

    Points already stored in ``out_dir`` (an interrupted run of the same spec) are not
    computed again. Raises :class:`~bd_ros.sweep.evaluate.PointError` for a point the core
    rejects, :class:`~bd_ros.sweep.store.StoreError` for a directory of another sweep.
    """
    from bd_ros.common import progress_bar
    from .plots import base_note, plot_entry

    started = time.time()
    problem = problem_of(spec)
    columns = spec.points()
    n = spec.n_points
    resolve(problem, columns, np.arange(n))              # every point valid, before any work
    store = ResultStore(out_dir, spec.fingerprint(), n)
    done = store.finished_points()
    todo = np.setdiff1d(np.arange(n), done)
    size = spec.batch_size or default_batch_size(spec.model)
    batches = make_batches(problem, columns, todo, size)
    computed = 0
    t0 = time.perf_counter()
    bar = progress_bar(total=int(todo.size), desc='bd-sweep', disable=not progress, unit='pt')
    try:
        for result in executor.run(batches):
            store.add(result)
            k = len(result['point'])
            computed += k
            bar.update(k)
    finally:
        store.flush()
        bar.close()
    compute_s = time.perf_counter() - t0
    table = store.merge()
    cols = {name: table.column(name).to_numpy(zero_copy_only=False)
            for name in table.column_names}
    plots = []
    for p in spec.plots:
        path = os.path.join(out_dir, p.file_name)
        plots.append(plot_entry(cols, spec, p, path, base_note(spec)))
    summary = {
        'spec_file': spec.path, 'spec': spec.doc, 'mode': spec.mode, 'base': spec.base_source,
        'base_values': spec.base_values, 'model': spec.model, 'duration': spec.duration,
        'varied': list(spec.names),
        'points': {'total': n, 'computed': computed, 'reused': int(done.size)},
        'batch_size': size,
        'executor': {'kind': executor.name, 'workers': executor.workers,
                     'address': getattr(executor, 'address', None),
                     'pool_restarts': getattr(executor, 'restarts', 0)},
        'units': _column_units(spec),
        'columns': list(cols),
        'timings': {'started': datetime.datetime.fromtimestamp(started, datetime.timezone.utc)
                    .isoformat(timespec='seconds'),
                    'compute_s': compute_s, 'total_s': time.time() - started,
                    'points_per_s': computed / compute_s if computed and compute_s > 0
                    else None},
        'versions': _versions(),
        'results': 'results.parquet', 'plots': [os.path.basename(p) for p in plots],
    }
    from bd_ros.common import json_safe
    path = os.path.join(out_dir, 'sweep.json')
    with open(path + '.tmp', 'w', encoding='utf-8') as f:
        json.dump(json_safe(summary), f, indent=2, allow_nan=False)
    os.replace(path + '.tmp', path)
    return SweepOutcome(n_points=n, computed=computed, reused=int(done.size),
                        results=os.path.join(out_dir, 'results.parquet'), summary=path,
                        plots=plots, compute_s=compute_s)
