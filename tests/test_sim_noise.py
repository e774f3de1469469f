"""``bd-sim --temperature --seed --runs``: noisy runs and ensembles, against the core.

Statistical tolerance: four standard errors from the run count N (a 2D spread of N runs has
2 (N - 1) degrees of freedom: relative standard error sqrt(2 / (N - 1)) per time; the fit
through all sample times is no less precise than the spread at the last time).
"""
import json
import math

import numpy as np

from bd_ros.core.noise import NoiseSettings, diffusion_coefficients
from bd_ros.core.params import RobotParams
from bd_ros.core.simulator import Simulator
from ros_helpers import bd_sim_in_process as call


def call_json(*args) -> dict:
    r = call(*args, '--json')
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_ensemble_runs_and_fitted_diffusion_against_the_theory():
    n = 200
    doc = call_json('--temperature', 293, '--seed', 4, '--runs', n, '--duration', 1,
                    '--a', 0, '--b', 0)
    assert len(doc['runs']) == n and doc['ensemble']['n_runs'] == n
    theory = diffusion_coefficients(RobotParams(), 293.0)[0]
    ens = doc['ensemble']
    assert ens['theory_translational_diffusion_m2_s'] == theory
    assert abs(ens['fitted_translational_diffusion_m2_s'] - theory) < \
        4 * theory * math.sqrt(2 / (n - 1))
    finals = np.array([[r['final']['x'], r['final']['y']] for r in doc['runs']])
    assert np.allclose(ens['mean_displacement'], finals.mean(axis=0), rtol=1e-12, atol=0)
    assert math.isclose(ens['mean_squared_displacement'], np.mean(np.sum(finals ** 2, axis=1)),
                        rel_tol=1e-12)


def test_run_zero_is_the_simulator_with_the_same_seed():
    doc = call_json('--temperature', 293, '--seed', 9, '--runs', 2, '--duration', 2,
                    '--a', 200, '--b', 80)
    sim = Simulator(RobotParams(), 'averaged', (200.0, 80.0, None),
                    noise=NoiseSettings(293.0, 9))
    for _ in range(100):                                    # the node's 50 Hz ticks
        sim.advance(0.02)
    got = doc['runs'][0]['final']
    assert abs(got['x'] - sim.pose[0]) < 1e-15 and abs(got['y'] - sim.pose[1]) < 1e-15
    assert abs(got['heading'] - sim.pose[2]) < 1e-12
    other = doc['runs'][1]['final']
    assert math.hypot(other['x'] - got['x'], other['y'] - got['y']) > 1e-9
    assert doc['noise']['seed'] == 9 and doc['noise']['temperature_k'] == 293.0


def test_bad_noise_flags_are_one_line_errors():
    for args, text in ((('--runs', 0), '--runs must be >= 1'),
                       (('--temperature', -3), '--temperature'),
                       (('--dimensionless', '--temperature', 293), 'needs an SI robot')):
        r = call(*args)
        assert r.returncode == 2 and text in r.stderr and len(r.stderr.splitlines()) == 1


def test_bd_report_draws_the_msd_of_an_ensemble(tmp_path, capsys):
    from bd_ros.cli.report import main as report
    r = call('--temperature', 293, '--runs', 20, '--duration', 0.5, '--a', 0, '--b', 0,
             '--json')
    path = tmp_path / 'ens.json'
    path.write_text(r.stdout)
    assert report([str(path), '--out', str(tmp_path / 'rep')]) == 0
    out = capsys.readouterr().out
    assert 'ensemble of 20 runs' in out and 'D_t fitted' in out
    png = tmp_path / 'rep' / 'msd.png'
    assert png.stat().st_size > 10_000
    single = tmp_path / 'single.json'
    single.write_text(call('--duration', 1, '--json').stdout)
    assert report([str(single)]) == 2
    err = capsys.readouterr().err
    assert 'no ensemble' in err and len(err.splitlines()) == 1
