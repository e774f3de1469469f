#!/usr/bin/env python3
"""Speed of the full model: bd_ros's compiled DOP853 against a straightforward baseline.

Target: simulating 1000 forcing periods of the spring robot must be at least 20x
faster than ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10, atol 1e-13) on a right-hand side
that solves the rate equations with ``numpy.linalg.solve`` at every call
(:func:`bd_ros.core.model.full.rates_linear_system`), at the same accuracy. Measured here side by side,
in one process, on the same case and the same tolerances:

* ``baseline``: ``solve_ivp`` + ``rates_linear_system``;
* ``scipy + compiled rates``: ``solve_ivp`` on the compiled closed-form rates (where the time of
  the baseline goes: the right-hand side, or the integrator's Python);
* ``bd_ros FullModel``: the compiled closed-form rates inside the compiled DOP853.

Accuracy: each final state is compared with a reference run at rtol 1e-13 (bd_ros's integrator;
the baseline's agreement with it checks both, as the two right-hand sides are independent
implementations). The numba compile time (first call, cold cache) and the cache-load time are
measured separately in fresh interpreters.

Usage: ``python bench/bench_full_model.py [--periods N] [--repeat R] [--json]``
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bd_ros.core.model.forcing import Forcing  # noqa: E402
from bd_ros.core.model.full import FullModel, rates_linear_system  # noqa: E402
from bd_ros.core.model.params import Dimensionless  # noqa: E402

RTOL, ATOL = 1e-10, 1e-13           # the target's tolerances, for every contender
REF_RTOL, REF_ATOL = 1e-13, 1e-16   # the reference run

_COMPILE_PROBE = textwrap.dedent('''\
    import json, time
    t0 = time.perf_counter()
    from bd_ros.core import Dimensionless, Forcing, FullModel
    t1 = time.perf_counter()
    m = FullModel(Dimensionless(), Forcing.elliptic(1.0, 0.4))
    s = m.initial_state()
    m.simulate(s, [1.0])        # integrate_dop853 (and the rates it inlines)
    m.rates(0.0, s)             # full_rates
    t2 = time.perf_counter()
    print(json.dumps({'import_s': t1 - t0, 'first_call_s': t2 - t1}))
    ''')


def case():
    """physics.md section 5's spring robot: R1 = 1.3, R2 = 0.7, delta = 0.01, eps = 0.05,
    alpha = 1, k = 0.2, forcing a = 1, b = 0.4."""
    p = Dimensionless(robot_type='spring', R1=1.3, R2=0.7, delta=0.01, eps=0.05, alpha=1.0,
                      k=0.2)
    f = Forcing.elliptic(1.0, 0.4)
    return p, f


def compile_times() -> dict:
    """First-call time of the kernels in a fresh interpreter: cold cache, then warm."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(REPO))
        for label in ('cold', 'warm'):
            r = subprocess.run([sys.executable, '-c', _COMPILE_PROBE], env=env, cwd=cache,
                               capture_output=True, text=True, timeout=600)
            if r.returncode != 0:
                raise RuntimeError(f'compile probe failed:\n{r.stderr}')
            out[label] = json.loads(r.stdout.splitlines()[-1])
    return out


def timed(fn, repeat: int = 1):
    """``(best wall seconds, best CPU seconds, last result)`` over ``repeat`` calls.

    CPU time (this process) is reported too: on a shared machine it is the steadier number.
    """
    best, best_cpu, result = math.inf, math.inf, None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--periods', type=int, default=1000, help='forcing periods (default 1000)')
    ap.add_argument('--repeat', type=int, default=5,
                    help='runs of the fast contenders; the best is reported (default 5)')
    ap.add_argument('--baseline-repeat', type=int, default=1,
                    help='runs of the baseline (~20 s each at 1000 periods; default 1)')
    ap.add_argument('--no-compile', action='store_true',
                    help='skip the compile-time measurement (two fresh interpreters)')
    ap.add_argument('--json', action='store_true', help='print the numbers as JSON')
    args = ap.parse_args(argv)
    if min(args.periods, args.repeat, args.baseline_repeat) < 1:
        ap.error('--periods, --repeat and --baseline-repeat must be >= 1')

    p, f = case()
    fm = FullModel(p, f)
    y0 = fm.initial_state(0.0, 0.0, 0.3)               # spring at rest length
    T = 2 * math.pi * args.periods
    fm.integrator(y0, 0.0, RTOL, ATOL).advance_to([1.0])   # compiled / loaded before timing

    def ours(rtol=RTOL, atol=ATOL):
        st = fm.integrator(y0, 0.0, rtol, atol)
        y = st.advance_to([T])[-1]
        return y, st.n_rhs

    _, _, (y_ref, _) = timed(lambda: ours(REF_RTOL, REF_ATOL))

    def scipy_run(rhs):
        sol = solve_ivp(rhs, (0.0, T), y0, method='DOP853', rtol=RTOL, atol=ATOL)
        if not sol.success:
            raise RuntimeError(sol.message)
        return sol.y[:, -1], sol.nfev

    contenders = [
        ('baseline: solve_ivp + linalg.solve', args.baseline_repeat,
         lambda: scipy_run(lambda t, y: rates_linear_system(p, f, t, y))),
        ('solve_ivp + compiled rates', 1, lambda: scipy_run(fm.rates)),
        ('bd_ros FullModel (compiled DOP853)', args.repeat, ours),
    ]
    rows = []
    for name, repeat, fn in contenders:
        sec, cpu, (y, nfev) = timed(fn, repeat)
        err = np.abs(y - y_ref)
        rows.append({'name': name, 'seconds': sec, 'cpu_seconds': cpu,
                     'ms_per_period': 1e3 * sec / args.periods,
                     'cpu_ms_per_period': 1e3 * cpu / args.periods,
                     'rhs_calls_per_period': nfev / args.periods,
                     'us_per_rhs_call': 1e6 * sec / nfev,
                     'final_state_error': float(err.max()),
                     'heading_error': float(err[2])})
    speedup = rows[0]['seconds'] / rows[-1]['seconds']
    speedup_cpu = rows[0]['cpu_seconds'] / rows[-1]['cpu_seconds']
    result = {'periods': args.periods, 'rtol': RTOL, 'atol': ATOL,
              'reference': {'rtol': REF_RTOL, 'atol': REF_ATOL,
                            'final_state': [float(v) for v in y_ref]},
              'rows': rows, 'speedup': speedup, 'speedup_cpu': speedup_cpu}
    if not args.no_compile:
        result['compile'] = compile_times()

    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f'full model, spring robot (physics.md sec. 5: R1=1.3, R2=0.7, delta=0.01, eps=0.05, '
          f'k=0.2, a=1, b=0.4)')
    print(f'{args.periods} forcing periods, DOP853 rtol {RTOL:g} atol {ATOL:g}; errors: max |final '
          f'state - reference| (reference: rtol {REF_RTOL:g})')
    print(f'{"":38}{"ms/period":>11}{"(CPU)":>9}{"RHS calls/period":>18}{"us/RHS call":>13}'
          f'{"final error":>13}')
    for r in rows:
        print(f'{r["name"]:38}{r["ms_per_period"]:>11.4g}{r["cpu_ms_per_period"]:>9.4g}'
              f'{r["rhs_calls_per_period"]:>18.1f}{r["us_per_rhs_call"]:>13.3g}'
              f'{r["final_state_error"]:>13.2e}')
    print(f'speed-up of bd_ros over the baseline: {speedup:.0f}x wall, {speedup_cpu:.0f}x CPU '
          f'(required: 20x)')
    if 'compile' in result:
        c = result['compile']
        print(f'numba kernels, first call in a fresh interpreter: {c["cold"]["first_call_s"]:.2f} '
              f's compiling (cold cache), {c["warm"]["first_call_s"]:.3f} s loading the cache; '
              f'import of bd_ros.core {c["warm"]["import_s"]:.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
