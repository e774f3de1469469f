"""``bd-sweep`` and its core module :mod:`bd_ros.core.model.maps`.

The vectorized averaged model is checked against the core's scalar
:meth:`~bd_ros.core.model.averaged.MeanRates.rectilinear_states`; the table against the ``bd-sim``
command for the same parameters; the full-model columns against the physics (errors that fall
as eps and delta do). The executors: the same spec serially, on a local pool and on a Dask
``LocalCluster`` of two worker processes gives identical tables; a worker killed mid-sweep
(pool or Dask) and a sweep killed outright and run again both end with every point, the rerun
computing only the missing ones. Bad specs give one line naming the key.
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest

from bd_ros.cli import sweep as sweep_cli
from bd_ros.core.model.averaged import MeanRates
from bd_ros.core.model.forcing import Forcing
from bd_ros.core.model.maps import GroupArrays, mean_rate_coefficients, rectilinear_map
from bd_ros.core.model.params import Dimensionless

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / 'config' / 'bd_ros.yaml'
BIN = Path(sys.executable).parent
TIMEOUT = 180


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    return env


def write_spec(tmp_path: Path, text: str, name: str = 'spec.yaml') -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def sweep_main(*args) -> tuple[int, str]:
    """``bd-sweep`` in this process: exit status and stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = sweep_cli.main([str(a) for a in args])
    return code, err.getvalue()


def start_sweep(*args) -> subprocess.Popen:
    """The installed ``bd-sweep`` command, as a real process."""
    return subprocess.Popen([str(BIN / 'bd-sweep'), *map(str, args), '--quiet'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), cwd=str(REPO))


def finish(proc: subprocess.Popen) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f'{proc.args} did not finish in {TIMEOUT} s\n{err}') from None
    return proc.returncode, err


def table(out: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(out / 'results.parquet')
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


def summary(out: Path) -> dict:
    return json.loads((out / 'sweep.json').read_text())


def assert_tables_equal(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def wait_for(predicate, timeout: float = 60.0, what: str = 'condition'):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = predicate()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f'timed out waiting for {what}')


def parts(out: Path) -> list[Path]:
    return sorted((out / 'parts').glob('part-*.parquet'))


# --------------------------------------------------------------------------- core.maps
def _random_cases(n: int, seed: int):
    rng = np.random.default_rng(seed)
    params, ab = [], []
    for i in range(n):
        R1 = rng.uniform(0.5, 1.5)
        p = Dimensionless(robot_type='rod' if i % 3 == 0 else 'spring', R1=R1, R2=2 - R1,
                          delta=rng.uniform(1e-3, 0.2), eps=rng.uniform(0.01, 0.2),
                          alpha=rng.uniform(-2, 2), k=10 ** rng.uniform(-3, 1))
        a, b = rng.uniform(-2, 2, 2)
        if i % 25 == 0:
            a = b = 0.0                 # still
        elif i % 17 == 0:
            b = a                       # circular forcing: the spring always rotates
        elif i % 11 == 0:
            b = 0.0                     # unidirectional: G = 0
        params.append(p)
        ab.append((a, b))
    return params, np.array(ab)


def _vectorized(params, ab, variant='averaged'):
    g = GroupArrays.from_params(params)
    n = len(params)
    w, v = mean_rate_coefficients(g, [1], (1j * ab[:, 0])[:, None],
                                  ab[:, 1].astype(complex)[:, None], np.full((n, 1), -1j),
                                  variant=variant)
    return rectilinear_map(w, v)


@pytest.mark.parametrize('variant', ['averaged', 'printed'])
def test_maps_equal_the_scalar_rectilinear_states(variant):
    params, ab = _random_cases(240, seed=3)
    m = _vectorized(params, ab, variant)
    seen = set()
    for i, p in enumerate(params):
        rates = MeanRates(p, Forcing.elliptic(*ab[i]), variant)
        states = rates.rectilinear_states()
        stable = [s for s in states if s.stable]
        regime = 'still' if rates.is_zero else ('straight' if stable else 'rotating')
        seen.add(regime)
        assert m.regime_names[i] == regime, i
        assert m.n_states[i] == len(states), i
        if regime != 'straight':
            assert math.isnan(m.heading[i]) and math.isnan(m.course[i])
            continue
        # The copy with heading in [0, pi) (both copies are stable for a spring); a rod's
        # only stable heading folded into [0, pi).
        s = ([s for s in stable if 0 <= s.heading < math.pi] or stable)[0]
        assert m.heading[i] == pytest.approx(s.heading % math.pi, abs=1e-12), i
        assert m.course[i] == pytest.approx(s.course, abs=1e-12), i
        assert m.speed[i] == pytest.approx(s.speed, rel=1e-12, abs=1e-300), i
        assert m.time_constant[i] == pytest.approx(s.time_constant, rel=1e-9), i
    assert seen == {'straight', 'rotating', 'still'}


def test_maps_is_part_of_the_ros_free_core():
    code = ('import sys, bd_ros.core.model.maps; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rosidl_runtime_py", "std_msgs", "bd_ros") and not '
            'm.startswith("bd_ros.core")))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       env=_env(), timeout=TIMEOUT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['bd_ros']"


def test_maps_of_a_batch_do_not_depend_on_the_other_points():
    params, ab = _random_cases(90, seed=5)
    whole = _vectorized(params, ab)
    for lo, hi in ((0, 37), (37, 90)):
        part = _vectorized(params[lo:hi], ab[lo:hi])
        for name in ('regime', 'heading', 'course', 'speed', 'time_constant', 'n_states'):
            np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[lo:hi])


# --------------------------------------------------------------------------- against bd-sim
def test_points_equal_bd_sim(tmp_path):
    spec = write_spec(tmp_path, f"""
base: {CONFIG}
model: averaged
vary:
  forcing_b_m_s2: [-120.0, 80.0, 195.0]
  stiffness_n_m: [2.0e-6, 9.5e-6, 4.0e-4]
""")
    out = tmp_path / 'out'
    code, err = sweep_main(spec, '--out', out, '--workers', '1', '--quiet')
    assert code == 0, err
    t = table(out)
    assert len(t['point']) == 9
    assert set(t['regime']) == {'straight', 'rotating'}
    # Points 0 (b = -120, soft spring), 4 (the shipped robot and forcing) and 8 (b = 195,
    # stiffest spring: rotating).
    picks = [0, 4, 8]
    procs = [subprocess.Popen(
        [str(BIN / 'bd-sim'), '--config', str(CONFIG), '--b', repr(float(t['forcing_b_m_s2'][i])),
         '--stiffness', repr(float(t['stiffness_n_m'][i])), '--duration', '1', '--json'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
        for i in picks]
    # And a dimensionless point, against bd-sim --dimensionless.
    dspec = write_spec(tmp_path, """
base: {dimensionless: {eps: 0.05, delta: 0.01, alpha: 1, R1: 1.3, R2: 0.7, k: 0.2}}
vary:
  b: [0.4]
  a: [1.0, -0.7]
""", 'dimensionless.yaml')
    dout = tmp_path / 'dout'
    code, err = sweep_main(dspec, '--out', dout, '--workers', '1', '--quiet')
    assert code == 0, err
    d = table(dout)
    procs.append(subprocess.Popen(
        [str(BIN / 'bd-sim'), '--dimensionless', '--eps', '0.05', '--delta', '0.01', '--alpha',
         '1', '--R1', '1.3', '--R2', '0.7', '--k', '0.2', '--a', '-0.7', '--b', '0.4',
         '--duration', '1', '--json'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()))
    rows = [(t, i, 'speed_m_s', 'time_constant_s') for i in picks] + [
        (d, 1, 'speed', 'time_constant')]
    for (tab, i, speed, tau), proc in zip(rows, procs):
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
        assert proc.returncode == 0, stderr
        sim = json.loads(stdout)
        assert tab['regime'][i] == sim['regime']
        stable = [s for s in sim['rectilinear_states'] if s['stable']]
        assert tab['n_states'][i] == len(sim['rectilinear_states'])
        if sim['regime'] != 'straight':
            assert math.isnan(tab['heading_rad'][i]) and math.isnan(tab[speed][i])
            continue
        s = next(s for s in stable if 0 <= s['heading'] < math.pi)
        assert tab['heading_rad'][i] == pytest.approx(s['heading'], abs=1e-12)
        assert tab['course_rad'][i] == pytest.approx(s['course'], abs=1e-12)
        assert tab[speed][i] == pytest.approx(s['speed'], rel=1e-12)
        assert tab[tau][i] == pytest.approx(s['time_constant'], rel=1e-9)


# --------------------------------------------------------------------------- executors
COMPARE_SPEC = """
base: {dimensionless: {eps: 0.05, delta: 0.01, alpha: 1, R1: 1.3, R2: 0.7, k: 0.2, a: 1, b: 0.4}}
model: compare
vary:
  eps: [0.02, 0.04, 0.08]
  k: [0.2, 2.0]
duration: 75.398223686155           # 12 forcing periods
batch_size: 2
plot:
  - {x: eps, y: k, value: [rotation_rate_error, regime]}
  - {x: eps, value: velocity_error}
"""


@pytest.fixture(scope='module')
def dask_cluster():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    yield cluster, client
    client.close()
    cluster.close()


def test_serial_pool_and_dask_give_identical_tables(tmp_path, dask_cluster):
    cluster, _ = dask_cluster
    spec = write_spec(tmp_path, COMPARE_SPEC)
    runs = {'serial': ['--workers', '1'], 'pool': ['--workers', '2'],
            'dask': ['--scheduler', cluster.scheduler_address]}
    tables = {}
    for name, extra in runs.items():
        out = tmp_path / name
        code, err = sweep_main(spec, '--out', out, '--quiet', *extra)
        assert code == 0, err
        s = summary(out)
        assert s['executor']['kind'] == name
        assert s['points'] == {'total': 6, 'computed': 6, 'reused': 0}
        tables[name] = table(out)
        for png in s['plots']:
            assert (out / png).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    t = tables['serial']
    np.testing.assert_array_equal(t['point'], np.arange(6))
    np.testing.assert_array_equal(t['eps'], [0.02, 0.02, 0.04, 0.04, 0.08, 0.08])
    assert np.all(t['periods'] + t['warmup_periods'] == 12) and set(t['error']) == {''}
    assert np.all(t['warmup_periods'] > 0)
    assert_tables_equal(tables['pool'], t)
    assert_tables_equal(tables['dask'], t)


def test_validity_columns_shrink_with_eps_and_delta(tmp_path):
    # The averaged model is the O(eps^2, delta) limit of the full one (physics.md sec. 5):
    # halving eps and delta together must shrink both relative errors, by about half.
    spec = write_spec(tmp_path, """
base: {dimensionless: {alpha: 1, R1: 1.3, R2: 0.7, k: 0.2, a: 1, b: 0.4}}
model: full
vary:
  eps: [0.04, 0.02, 0.01]
  delta: [0.02, 0.01, 0.005]
duration: 125.66370614359172        # 20 forcing periods
""")
    out = tmp_path / 'out'
    code, err = sweep_main(spec, '--out', out, '--workers', '1', '--quiet')
    assert code == 0, err
    t = table(out)
    diagonal = [0, 4, 8]
    np.testing.assert_array_equal(t['eps'][diagonal], [0.04, 0.02, 0.01])
    np.testing.assert_array_equal(t['delta'][diagonal], [0.02, 0.01, 0.005])
    for name in ('rotation_rate_error', 'velocity_error'):
        e = t[name][diagonal]
        assert np.all(e[1:] < 0.7 * e[:-1]), (name, e)
        assert e[-1] < 0.05, (name, e)


def _pool_workers(proc: subprocess.Popen) -> list[psutil.Process]:
    """The pool's worker processes: children of the sweep's forkserver process."""
    try:
        kids = psutil.Process(proc.pid).children()
    except psutil.NoSuchProcess:
        return []
    return [w for k in kids if 'forkserver' in ' '.join(k.cmdline()) for w in k.children()]


DIMENSIONLESS_BASE = {'robot_type': 'spring', 'R1': 1.3, 'R2': 0.7, 'delta': 0.01, 'eps': 0.05,
                      'alpha': 1.0, 'k': 0.2, 'a': 1.0, 'b': 0.4, 'heading': 0.0}
FULL_SPEC = """
base: {dimensionless: {eps: 0.05, delta: 0.01, alpha: 1, R1: 1.3, R2: 0.7, k: 0.2, a: 1, b: 0.4}}
model: full
vary:
  eps: {linspace: [0.02, 0.06, %d]}
duration: %r
"""
#: Seconds of work, on one worker, of the sweeps that the tests interrupt: well past the first
#: part file (written a second after the first point finishes), however fast the machine.
INTERRUPTED_WORK_S = 6.0


@pytest.fixture(scope='module')
def run_periods() -> Callable[[int], int]:
    """Forcing periods per point for ``n`` points to take about ``INTERRUPTED_WORK_S`` on one
    worker on this machine, as it is loaded now (measured on a short run)."""
    from bd_ros.sweep.evaluate import Problem, compute_batch
    problem = Problem('dimensionless', {**DIMENSIONLESS_BASE}, 'full', 2 * math.pi * 400)
    compute_batch(problem, np.array([0]), {'eps': np.array([0.04])})      # compiled, warm
    t0 = time.perf_counter()
    compute_batch(problem, np.array([0]), {'eps': np.array([0.04])})
    per_period = (time.perf_counter() - t0) / 400

    def periods(n: int) -> int:
        return max(200, int(INTERRUPTED_WORK_S / (n * per_period)))
    return periods


def test_a_killed_pool_worker_does_not_lose_points(tmp_path, run_periods):
    spec = write_spec(tmp_path, FULL_SPEC % (16, 2 * math.pi * run_periods(16)))
    out = tmp_path / 'out'
    proc = start_sweep(spec, '--out', out, '--workers', '2')
    workers = wait_for(lambda: len(_pool_workers(proc)) == 2 and _pool_workers(proc),
                       what='two pool workers')
    wait_for(lambda: parts(out), what='a first finished point')   # mid-sweep
    os.kill(workers[0].pid, signal.SIGKILL)
    assert proc.poll() is None, 'the sweep ended before the worker was killed'
    code, err = finish(proc)
    assert code == 0, err
    s = summary(out)
    assert s['executor']['pool_restarts'] >= 1
    t = table(out)
    np.testing.assert_array_equal(t['point'], np.arange(16))
    assert set(t['error']) == {''} and np.all(np.isfinite(t['rotation_rate_error']))


def test_a_killed_dask_worker_does_not_lose_points(tmp_path, dask_cluster, run_periods):
    cluster, client = dask_cluster
    spec = write_spec(tmp_path, FULL_SPEC % (16, 2 * math.pi * run_periods(16)))
    out = tmp_path / 'out'
    proc = start_sweep(spec, '--out', out, '--scheduler', cluster.scheduler_address)
    wait_for(lambda: parts(out), what='a first finished point')
    pids = client.run(os.getpid)
    os.kill(next(iter(pids.values())), signal.SIGKILL)
    assert proc.poll() is None, 'the sweep ended before the worker was killed'
    code, err = finish(proc)
    assert code == 0, err
    t = table(out)
    np.testing.assert_array_equal(t['point'], np.arange(16))
    assert set(t['error']) == {''}


def test_a_killed_sweep_resumed_computes_only_the_missing_points(tmp_path, run_periods):
    spec = write_spec(tmp_path, FULL_SPEC % (24, 2 * math.pi * run_periods(24)))
    out = tmp_path / 'out'
    proc = start_sweep(spec, '--out', out, '--workers', '1')
    wait_for(lambda: parts(out), what='a first finished point')
    proc.kill()                                     # nothing flushed on the way out
    proc.communicate(timeout=TIMEOUT)
    stored = np.concatenate([pq.read_table(p).column('point').to_numpy() for p in parts(out)])
    assert 0 < stored.size < 24, 'the sweep was not interrupted mid-way'
    before = set(parts(out))
    code, err = sweep_main(spec, '--out', out, '--workers', '2', '--quiet')
    assert code == 0, err
    s = summary(out)
    assert s['points'] == {'total': 24, 'computed': 24 - stored.size, 'reused': stored.size}
    new = np.concatenate([pq.read_table(p).column('point').to_numpy()
                          for p in set(parts(out)) - before])
    np.testing.assert_array_equal(np.sort(new), np.setdiff1d(np.arange(24), stored))
    t = table(out)
    np.testing.assert_array_equal(t['point'], np.arange(24))
    np.testing.assert_array_equal(t['eps'], np.linspace(0.02, 0.06, 24))
    # Run again: everything is there, nothing is computed.
    code, err = sweep_main(spec, '--out', out, '--workers', '1', '--quiet')
    assert code == 0, err
    assert summary(out)['points'] == {'total': 24, 'computed': 0, 'reused': 24}


def test_random_parameters_draw_jointly_and_repeatably(tmp_path):
    text = f"""
base: {CONFIG}
vary:
  forcing_b_m_s2: {{random: {{low: -250, high: 250, n: 20, seed: 7}}}}
  stiffness_n_m: {{random: {{low: 1.0e-7, high: 1.0e-4, n: 20, log: true}}}}
  forcing_a_m_s2: [150.0, 200.0]
plot:
  - {{x: forcing_b_m_s2, y: stiffness_n_m, value: heading_rad, at: {{forcing_a_m_s2: 200}}}}
"""
    spec = write_spec(tmp_path, text)
    out = tmp_path / 'out'
    code, err = sweep_main(spec, '--out', out, '--workers', '1', '--quiet')
    assert code == 0, err
    t = table(out)
    assert len(t['point']) == 40
    b, k, a = t['forcing_b_m_s2'], t['stiffness_n_m'], t['forcing_a_m_s2']
    assert np.all((-250 <= b) & (b <= 250)) and np.all((1e-7 <= k) & (k <= 1e-4))
    assert len(set(b)) == 20 and len(set(k)) == 20
    # Each draw is one (b, k) pair, taken with every value of the grid axis.
    pairs = {x: set() for x in (150.0, 200.0)}
    for bi, ki, ai in zip(b, k, a):
        pairs[ai].add((bi, ki))
    assert pairs[150.0] == pairs[200.0] and len(pairs[150.0]) == 20
    # Log-uniform: half the draws below the geometric middle (1e-5.5): binomial(20, 1/2), 10
    # +- 2.24; within 4 standard deviations.
    assert 1 <= np.sum(k < 10 ** -5.5) / 2 <= 19
    # The same seed draws the same points; another seed, others.
    out2 = tmp_path / 'again'
    assert sweep_main(spec, '--out', out2, '--workers', '1', '--quiet')[0] == 0
    np.testing.assert_array_equal(table(out2)['forcing_b_m_s2'], b)
    spec.write_text(text.replace('seed: 7', 'seed: 8'))
    out3 = tmp_path / 'other'
    assert sweep_main(spec, '--out', out3, '--workers', '1', '--quiet')[0] == 0
    assert not np.any(np.isin(table(out3)['forcing_b_m_s2'], b))
    assert (out / summary(out)['plots'][0]).is_file()


# --------------------------------------------------------------------------- bad specs
@pytest.mark.parametrize('body, expected', [
    (f'base: {CONFIG}\nvary:\n  stifness_n_m: [1.0e-6]\n',
     'vary.stifness_n_m: unknown parameter (dynamics_node has no parameter of that name)'),
    (f'base: {CONFIG}\nvary:\n  update_rate_hz: [10.0]\n',
     'vary.update_rate_hz: does not enter a sweep'),
    (f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: {{linspace: [-100, 100, 0]}}\n',
     'vary.forcing_b_m_s2: empty range'),
    (f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: []\n', 'vary.forcing_b_m_s2: empty range'),
    (f'base: {CONFIG}\nvary:\n  stiffness_n_m: [1.0e-6, -2.0e-6]\n',
     'vary.stiffness_n_m[1]: stiffness_n_m: must be >= 0 N/m, got -2e-06'),
    (f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: [10.0, 20.0]\n  radius1_m: [2.0e-5, 1.6e-3]\n',
     'vary: point 1 (forcing_b_m_s2=10, radius1_m=0.0016): rest_length_m must exceed '
     'radius1_m + radius2_m'),
    ('base: {dimensionless: {eps: 0.05}}\nvary:\n  delta: [0.01, 1.5]\n',
     'vary: point 1 (delta=1.5): delta = 3R/(4L) must be < 1'),
    ('base: {dimensionless: {eps: 0.05}}\nvary:\n  L: [1.0]\n', 'vary.L: unknown parameter'),
    (f'base: {CONFIG}\nmodel: exact\nvary:\n  forcing_b_m_s2: [1.0]\n', 'model: must be one of'),
    (f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: [1.0]\nplot:\n  - {{x: forcing_b_m_s2, '
     f'value: speed}}\n', "plot[0].value: 'speed' is not a result column"),
    ('base: nowhere.yaml\nvary:\n  b: [1.0]\n', "base: no such params file 'nowhere.yaml'"),
    (f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: [1.0]\nduration: 5\n',
     'duration: the dimensionless duration (1/omega) goes with a dimensionless base'),
])
def test_bad_spec_gives_one_line_naming_the_key(tmp_path, body, expected):
    spec = write_spec(tmp_path, body)
    out = tmp_path / 'out'
    code, err = sweep_main(spec, '--out', out, '--quiet')
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('bd-sweep: error: '), err
    assert expected in err, err
    assert not out.exists(), 'nothing is written for a bad spec'


def test_an_output_directory_of_another_sweep_is_refused(tmp_path):
    spec = write_spec(tmp_path, f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: [1.0, 2.0]\n')
    out = tmp_path / 'out'
    assert sweep_main(spec, '--out', out, '--workers', '1', '--quiet')[0] == 0
    spec.write_text(f'base: {CONFIG}\nvary:\n  forcing_b_m_s2: [1.0, 3.0]\n')
    code, err = sweep_main(spec, '--out', out, '--workers', '1', '--quiet')
    assert code == 2 and err.count('\n') == 1
    assert 'holds results of a different sweep' in err
