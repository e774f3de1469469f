"""``bd-sim --temperature --seed --runs``: noisy runs and ensembles, against the core.

Statistical tolerance: four standard errors from the run count N (a 2D spread of N runs has
2 (N - 1) degrees of freedom: relative standard error sqrt(2 / (N - 1)) per time; the fit
through all sample times is no less precise than the spread at the last time).
"""
import json
import math

import numpy as np

from bd_ros.core.model.noise import NoiseSettings, diffusion_coefficients
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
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


def test_the_shipped_configuration_at_room_temperature():
    """bd-sim --config config/bd_ros.yaml --temperature 293: noisy with the file's seed and
    noise grid, the same trajectory as the core's Simulator built with those settings; and
    --temperature 0 gives the deterministic run."""
    from bd_ros.config import load_params_file
    from bd_ros.core.world.build import make_simulator
    from shipped import CONFIG
    values = dict(load_params_file(str(CONFIG), 'dynamics_node'), temperature_k=293.0)
    doc = call_json('--config', str(CONFIG), '--duration', 20, '--temperature', 293)
    assert doc['noise']['temperature_k'] == 293.0
    assert doc['noise']['seed'] == values['noise_seed']
    sim = make_simulator(values)
    for _ in range(1000):                                   # the node's 50 Hz ticks
        sim.advance(0.02)
    got = doc['final']
    assert abs(got['x'] - sim.pose[0]) < 1e-15 and abs(got['y'] - sim.pose[1]) < 1e-15
    quiet = call_json('--config', str(CONFIG), '--duration', 20, '--temperature', 0)
    plain = make_simulator(dict(values, temperature_k=0.0))
    for _ in range(1000):
        plain.advance(0.02)
    assert abs(quiet['final']['x'] - plain.pose[0]) < 1e-9 * abs(plain.pose[0])
    # The noise moved it: about sqrt(4 D_t 20 s) = 0.6 um, far above rounding.
    assert math.hypot(got['x'] - quiet['final']['x'], got['y'] - quiet['final']['y']) > 1e-8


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


def test_a_noise_grid_too_coarse_for_the_full_model_is_a_warning(tmp_path):
    """The full model resolves the spring's relaxation: k (1/zeta1 + 1/zeta2), by hand from
    the shipped robot (18 ms); 50 ms cells are reported, 1 ms cells and the averaged model not."""
    import yaml
    from shipped import CONFIG
    doc = yaml.safe_load(CONFIG.read_text())
    v = doc['/**/dynamics_node']['ros__parameters']
    zeta1, zeta2 = (6 * math.pi * v['viscosity_pa_s'] * v[r] for r in ('radius1_m', 'radius2_m'))
    relax_s = 1.0 / (v['stiffness_n_m'] * (1 / zeta1 + 1 / zeta2))

    def run(model, step):
        v.update(model=model, noise_step_s=step, temperature_k=293.0)
        path = tmp_path / f'{model}_{step}.yaml'
        path.write_text(yaml.safe_dump(doc))
        r = call('--config', str(path), '--duration', 0.2)
        assert r.returncode == 0, r.stderr
        return r.stderr

    err = run('full', 0.05)
    assert 'noise_step_s = 0.05 s is too coarse for the full model' in err
    assert f'spring relaxation time is {relax_s:.3g} s' in err
    assert 'too coarse' not in run('full', 1e-3) + run('averaged', 0.05)
