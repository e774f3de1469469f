"""``bd-sim``, the offline simulator, run as the installed console script (a real subprocess).

Checks the JSON summary (fields, units) against independent computations: the core's
integrators called directly here, physics.md section 4's closed forms evaluated from the SI
parameters by hand, the SI <-> dimensionless scaling, and the parameters a ROS node receives from
the same ``--params-file`` (rclpy's own parsing). Also: ``--compare``, forcing files, validity
warnings, progress on stderr only, and one-line errors for every kind of bad input.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shipped import NOISE_FREE_CONFIG

from ros_helpers import bd_sim_in_process

REPO = Path(__file__).resolve().parent.parent
# The shipped robot and forcing without thermal noise: these cases compare with closed forms
# and the core (the shipped noise is tested in test_sim_noise.py).
CONFIG = NOISE_FREE_CONFIG
BD_SIM = Path(sys.executable).parent / 'bd-sim'
TWO_PI = 2 * math.pi
TIMEOUT = 120


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop('PYTHONWARNINGS', None)
    # This tree's code, whatever the venv's editable install points at.
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    return env


def start(*args) -> subprocess.Popen:
    """Start the installed ``bd-sim`` (it must exist: the package is pip-installed)."""
    assert BD_SIM.exists(), f'console script {BD_SIM} is not installed (pip install -e .)'
    return subprocess.Popen([str(BD_SIM), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            env=_env(), cwd=str(REPO))


def finish(proc: subprocess.Popen) -> subprocess.CompletedProcess:
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f'{proc.args} did not finish in {TIMEOUT} s\n{err}') from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run(*args) -> subprocess.CompletedProcess:
    return finish(start(*args))


def run_json(*args, stderr_empty: bool = True) -> dict:
    r = run(*args, '--json')
    assert r.returncode == 0, f'{r.args} failed:\n{r.stderr}'
    if stderr_empty:
        assert r.stderr == '', r.stderr
    return json.loads(r.stdout)


call = bd_sim_in_process


def call_json(*args) -> dict:
    r = call(*args, '--json')
    assert r.returncode == 0, r.stderr
    assert r.stderr == '', r.stderr
    return json.loads(r.stdout)


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope='module')
def config_values():
    from bd_ros import config
    return config.load_params_file(str(CONFIG), 'dynamics_node')


# --------------------------------------------------------------------- closed forms (by hand)
def si_groups(v: dict) -> dict:
    """physics.md section 1 from the SI parameters, independently of the core."""
    R1, R2, L = v['radius1_m'], v['radius2_m'], v['rest_length_m']
    R = (R1 + R2) / 2
    F = 6 * math.pi * v['viscosity_pa_s'] * R * L * v['omega_rad_s']
    m = v['excess_mass_kg'] * 1.0 / F
    g = {'R1': R1 / R, 'R2': R2 / R, 'delta': 3 * R / (4 * L), 'm': m,
         'k': v['stiffness_n_m'] / (6 * math.pi * v['viscosity_pa_s'] * R * v['omega_rad_s']),
         'V': L * v['omega_rad_s']}
    g['kappa'] = g['R1'] * g['R2']
    if v['robot_type'] == 'spring':
        g['eps'], g['alpha'] = m, 1.0        # only eps*alpha = m enters
    else:
        g['eps'] = v['rod_amplitude_m'] / L
        g['alpha'] = m / g['eps']
    return g


def spring_elliptic_states(R1, R2, delta, eps, alpha, k, a, b):
    """physics.md section 4, spring: sin 2 phi0 = Phi = -2abK/(a^2-b^2), speed
    eps^2 |mu gamma a b| / 2 along sign(mu a b) sigma(phi0); stable where
    K (a^2-b^2) cos 2phi0 < 0. Returns sorted (heading, stable, (vx, vy))."""
    kappa = R1 * R2
    K, gamma, mu = 2 * k / kappa, 2 * alpha / kappa, delta * alpha * (R1 - R2)
    Phi = -2 * a * b * K / (a * a - b * b)
    assert abs(Phi) <= 1, 'test case must have straight motion'
    speed = eps ** 2 * abs(mu * gamma * a * b) / 2
    sign = math.copysign(1.0, mu * a * b)
    out = []
    for two_phi in (math.asin(Phi), math.pi - math.asin(Phi)):
        stable = K * (a * a - b * b) * math.cos(two_phi) < 0
        for h in (two_phi / 2, two_phi / 2 + math.pi):
            h = math.remainder(h, TWO_PI)
            out.append((h, stable, (-sign * speed * math.sin(h), sign * speed * math.cos(h))))
    return sorted(out)


def check_states(reported: list, expected: list, v_scale: float = 1.0, tol: float = 1e-7):
    assert len(reported) == len(expected)
    for s, (h, stable, (vx, vy)) in zip(sorted(reported, key=lambda s: s['heading']), expected):
        assert set(s) >= {'heading', 'stable', 'velocity'}
        assert abs(math.remainder(s['heading'] - h, TWO_PI)) < tol
        assert s['stable'] is stable
        speed = math.hypot(vx, vy) * v_scale
        assert s['velocity'] == pytest.approx([vx * v_scale, vy * v_scale], abs=1e-6 * speed)
        assert s['course'] == pytest.approx(math.atan2(vy, vx), abs=1e-7)


# --------------------------------------------------------------------- SI runs
def test_json_summary_fields_units_and_agreement_with_core(config_values):
    from bd_ros.core.model.averaged import integrate_averaged
    from bd_ros.core.model.forcing import Forcing
    from bd_ros.config import robot_from_values

    d = run_json('--config', CONFIG, '--duration', 30, '--heading', 0.5)
    for key in ('model', 'units', 'end_time', 'final', 'mean_velocity', 'mean_rotation_rate',
                'rectilinear_states', 'regime', 'robot', 'initial', 'forcing'):
        assert key in d, key
    assert d['model'] == config_values['model'] == 'averaged'
    assert d['units']['length'] == 'm' and d['units']['time'] == 's'
    assert d['units']['velocity'] == 'm/s' and d['units']['rotation_rate'] == 'rad/s'
    assert d['end_time'] == pytest.approx(30.0, rel=1e-12)
    assert len(d['mean_velocity']) == 2 and -math.pi < d['final']['heading'] <= math.pi
    assert d['initial'] == {'x': config_values['initial_x_m'],
                            'y': config_values['initial_y_m'], 'heading': 0.5}

    # The same trajectory from the core's integrator, called directly.
    v = config_values
    robot = robot_from_values(v)
    L, om = robot.rest_length_m, robot.omega_rad_s
    t, Y = integrate_averaged(robot.dimensionless(),
                              Forcing.elliptic(v['forcing_a_m_s2'], v['forcing_b_m_s2']),
                              (v['initial_x_m'] / L, v['initial_y_m'] / L, 0.5), 30.0 * om)
    x, y, phi = Y[0, -1] * L, Y[1, -1] * L, Y[2, -1]
    scale = math.hypot(x, y)
    assert scale > 1e-6            # it moved: several um in 30 s
    assert d['final']['x'] == pytest.approx(x, abs=1e-8 * scale)
    assert d['final']['y'] == pytest.approx(y, abs=1e-8 * scale)
    assert math.remainder(d['final']['heading'] - phi, TWO_PI) == pytest.approx(0, abs=1e-8)
    assert d['mean_velocity'] == pytest.approx([(x - v['initial_x_m']) / 30.0,
                                                (y - v['initial_y_m']) / 30.0], rel=1e-8)
    # Started at 0.5 rad, the heading turns toward the stable state near 1.79 rad: no wrap.
    assert d['mean_rotation_rate'] == pytest.approx((phi - 0.5) / 30.0, rel=1e-8)

    # Predicted states: physics.md section 4's closed form, from the SI values by hand.
    g = si_groups(v)
    expected = spring_elliptic_states(g['R1'], g['R2'], g['delta'], g['eps'], g['alpha'],
                                      g['k'], v['forcing_a_m_s2'], v['forcing_b_m_s2'])
    check_states(d['rectilinear_states'], expected, v_scale=g['V'])
    assert d['regime'] == 'straight'
    # The paper's groups the run used.
    for key in ('R1', 'R2', 'delta', 'k'):
        assert d['robot']['groups'][key] == pytest.approx(g[key], rel=1e-12)
    assert d['robot']['groups']['m'] == pytest.approx(g['m'], rel=1e-12)


def test_plain_output_is_readable(config_values):
    r = run('--config', CONFIG, '--duration', 5)
    assert r.returncode == 0 and r.stderr == '', r.stderr
    out = r.stdout
    with pytest.raises(ValueError):
        json.loads(out)
    for text in ('spring', 'averaged model', 'a = 200', 'b = 80', 'straight', 'course',
                 'um/s', 'stable', 'result', 'mean velocity'):
        assert text in out, text
    d = call_json('--config', CONFIG, '--duration', 5)
    speeds = {f'{s["speed"] * 1e6:.4g} um/s' for s in d['rectilinear_states']}
    assert speeds and all(s in out for s in speeds)
    assert f'{math.degrees(d["final"]["heading"]):.2f} deg' in out


def test_si_and_dimensionless_runs_agree_through_the_scales(config_values):
    """The same robot in SI and in the paper's units: lengths scale by L, velocities by
    L*omega, times by 1/omega, rotation rates by omega (physics.md section 1)."""
    si = run_json('--config', CONFIG, '--duration', 40, '--heading', 2.5, '--model', 'full')
    g = si['robot']['groups']
    L, om = si['robot']['rest_length_m'], si['robot']['omega_rad_s']
    dl = call_json('--dimensionless', '--R1', repr(g['R1']), '--R2', repr(g['R2']),
                  '--delta', repr(g['delta']), '--eps', repr(g['eps']),
                  '--alpha', repr(g['alpha']), '--k', repr(g['k']),
                  '--a', config_values['forcing_a_m_s2'], '--b', config_values['forcing_b_m_s2'],
                  '--heading', 2.5, '--duration', repr(40 * om), '--model', 'full')
    assert dl['units']['length'] == 'L' and dl['units']['time'] == '1/omega'
    assert dl['end_time'] == pytest.approx(si['end_time'] * om, rel=1e-12)
    for k in ('x', 'y'):
        assert si['final'][k] == pytest.approx(dl['final'][k] * L, rel=1e-6, abs=1e-12)
    assert si['final']['heading'] == pytest.approx(dl['final']['heading'], abs=1e-8)
    assert si['mean_velocity'] == pytest.approx(np.array(dl['mean_velocity']) * L * om,
                                                rel=1e-6)
    assert si['mean_rotation_rate'] == pytest.approx(dl['mean_rotation_rate'] * om, rel=1e-6)
    for a, b in zip(si['rectilinear_states'], dl['rectilinear_states']):
        assert a['heading'] == pytest.approx(b['heading'], abs=1e-9)
        assert a['velocity'] == pytest.approx(np.array(b['velocity']) * L * om, rel=1e-6)


# --------------------------------------------------------------------- the paper's units
def test_dimensionless_paper_spring_case_full_model():
    """physics.md section 5: R1 = 1.3, R2 = 0.7, alpha = 1, a = 1, b = 0.4, k = 0.2,
    eps = 0.05, delta = 0.01. Corrected theory: stable heading 1.7868; direct simulation
    settles a few 0.01 rad away; speed 6.59e-6 (L omega)."""
    periods = 300
    d = run_json('--dimensionless', '--R1', 1.3, '--R2', 0.7, '--eps', 0.05, '--delta', 0.01,
                 '--alpha', 1, '--k', 0.2, '--a', 1, '--b', 0.4, '--model', 'full',
                 '--heading', 1.79, '--duration', repr(TWO_PI * periods))
    assert d['mode'] == 'dimensionless' and d['model'] == 'full'
    assert d['units']['time'] == '1/omega' and d['units']['velocity'] == 'L*omega'
    assert d['end_time'] == pytest.approx(TWO_PI * periods, rel=1e-12)
    assert d['periods'] == pytest.approx(periods, rel=1e-12)
    assert d['robot']['groups']['R1'] + d['robot']['groups']['R2'] == pytest.approx(2.0)
    assert d['robot']['groups']['K'] == pytest.approx(0.4396, abs=1e-4)
    expected = spring_elliptic_states(1.3, 0.7, 0.01, 0.05, 1.0, 0.2, 1.0, 0.4)
    check_states(d['rectilinear_states'], expected)
    stable = [s['heading'] for s in d['rectilinear_states'] if s['stable']]
    assert min(abs(h - 1.7868) for h in stable) < 5e-4
    # The full model stays near the predicted stable heading and moves at its speed.
    assert d['final']['mean_heading'] == pytest.approx(1.7868, abs=0.05)
    assert d['mean_speed'] == pytest.approx(6.59e-6, rel=0.05)
    course = math.atan2(d['mean_velocity'][1], d['mean_velocity'][0])
    predicted = next(s for s in d['rectilinear_states'] if abs(s['heading'] - 1.7868) < 1e-3)
    assert abs(math.remainder(course - predicted['course'], TWO_PI)) < 0.1


def test_dimensionless_rod_case_closed_form():
    """Rod, lt = sin t: sin phi0 = -gamma b, velocity eps^2 mu gamma G sigma(phi0), G = ab/2,
    stable where a cos phi0 < 0 (physics.md section 4)."""
    R1, R2, eps, delta, alpha, a, b = 0.8, 1.2, 0.04, 0.02, 0.5, 1.0, 0.5
    d = call_json('--dimensionless', '--robot', 'rod', '--R1', R1, '--eps', eps,
                 '--delta', delta, '--alpha', alpha, '--a', a, '--b', b, '--duration', 100)
    kappa = R1 * R2
    gamma, mu, G = 2 * alpha / kappa, delta * alpha * (R1 - R2), a * b / 2
    s0 = -gamma * b
    expected = []
    for h in (math.asin(s0), math.pi - math.asin(s0)):
        h = math.remainder(h, TWO_PI)
        v = eps ** 2 * mu * gamma * G
        expected.append((h, a * math.cos(h) < 0, (-v * math.sin(h), v * math.cos(h))))
    check_states(d['rectilinear_states'], sorted(expected))
    assert d['robot']['groups']['R2'] == pytest.approx(R2)   # R2 = 2 - R1


def test_spring_only_eps_times_alpha_matters():
    base = ('--dimensionless', '--k', 0.3, '--a', 1, '--b', 0.5, '--duration', 500,
            '--model', 'full', '--heading', 1.0)
    one = call_json(*base, '--eps', 0.04, '--alpha', 1.0)
    two = call_json(*base, '--eps', 0.08, '--alpha', 0.5)
    assert one['final']['heading'] == pytest.approx(two['final']['heading'], abs=1e-9)
    assert one['mean_velocity'] == pytest.approx(two['mean_velocity'], rel=1e-7)


# --------------------------------------------------------------------- --compare
def test_compare_averaged_close_to_full_printed_far_off():
    """The default robot (G = ab/2 != 0): corrected averaged within a few % of the full model;
    the printed equations predict rotation and miss the velocity by order one."""
    d = run_json('--config', CONFIG, '--compare', '--duration', 60, '--heading', 1.6)
    assert d['compare'] is True and d['reference'] == 'full'
    assert set(d['models']) == {'averaged', 'printed', 'full'}
    for name, s in d['models'].items():
        assert s['model'] == name and len(s['mean_velocity']) == 2
        assert s['end_time'] == pytest.approx(60.0)
    assert d['models']['averaged']['regime'] == 'straight'
    assert d['models']['printed']['regime'] == 'rotating'
    av, pr = d['differences']['averaged'], d['differences']['printed']
    assert av['mean_velocity_relative'] < 0.05
    assert abs(av['final_heading_difference']) < 0.1
    assert pr['mean_velocity_relative'] > 0.5
    assert pr['mean_rotation_rate_relative'] > 0.5 > av['mean_rotation_rate_relative']
    full, avg = d['models']['full'], d['models']['averaged']
    dv = math.hypot(avg['mean_velocity'][0] - full['mean_velocity'][0],
                    avg['mean_velocity'][1] - full['mean_velocity'][1])
    assert av['mean_velocity_difference'] == pytest.approx(dv, rel=1e-9)


def test_compare_plain_text_lists_the_models_and_differences():
    r = call('--dimensionless', '--compare', '--duration', 200)
    assert r.returncode == 0 and r.stderr == '', r.stderr
    for text in ('[averaged]', '[printed]', '[full]', 'differences from the full model'):
        assert text in r.stdout, text


# --------------------------------------------------------------------- forcing file
def test_forcing_file_elliptic_equals_flags_and_harmonics_match_core(tmp_path):
    from bd_ros.core.model.averaged import rectilinear_states
    from bd_ros.core.model.forcing import Forcing
    from bd_ros.core.model.params import Dimensionless

    ell = write(tmp_path, 'ell.yaml', '''\
        harmonics:
          - {order: 1, x: [0, 1.0], y: [0.4, 0]}
        ''')
    multi = write(tmp_path, 'multi.yaml', '''\
        harmonics:
          - {order: 1, x: [0, 1.0], y: [0.4, 0]}
          - {order: 2, x: [0.3, 0], y: [0, -0.2]}
          - {order: 3, x: [0, 0.1], y: [0.1, 0.05]}
        ''')
    common = ('--dimensionless', '--duration', 300, '--heading', 0.3, '--model', 'full')
    harm = run_json(*common, '--forcing-file', multi)
    flags = call_json(*common)
    from_file = call_json(*common, '--forcing-file', ell)
    assert from_file['final'] == pytest.approx(flags['final'], rel=1e-12, abs=1e-15)
    assert from_file['rectilinear_states'] == flags['rectilinear_states']
    assert harm['final']['heading'] != pytest.approx(flags['final']['heading'], abs=1e-3)
    assert [h['order'] for h in harm['forcing']['harmonics']] == [1, 2, 3]
    import yaml
    expected = rectilinear_states(Dimensionless(), Forcing.from_dict(yaml.safe_load(
        multi.read_text())))
    assert len(harm['rectilinear_states']) == len(expected) > 0
    for s, e in zip(harm['rectilinear_states'], expected):
        assert s['heading'] == pytest.approx(e.heading, abs=1e-9)
        assert s['stable'] is bool(e.stable)
        assert s['velocity'] == pytest.approx(list(e.velocity), rel=1e-9)


def test_forcing_file_in_si_mode_uses_m_s2(tmp_path, config_values):
    f = write(tmp_path, 'si.yaml', '''\
        harmonics:
          - {order: 1, x: [0, 200.0], y: [80.0, 0]}
        ''')
    a = call_json('--config', CONFIG, '--duration', 20, '--forcing-file', f)
    b = call_json('--config', CONFIG, '--duration', 20, '--a', 200, '--b', 80)
    assert a['final'] == pytest.approx(b['final'], rel=1e-10)
    assert 'a' not in a['forcing'] and a['forcing']['harmonics'][0]['x'] == [0.0, 200.0]


def test_forcing_file_rod_section_is_refused_for_the_spring_robot(tmp_path):
    """The rod's length oscillation means nothing to the spring robot: an error naming the
    section and the flag that simulates the rod robot, not a silently ignored section."""
    f = write(tmp_path, 'rod.yaml', '''\
        harmonics:
          - {order: 1, x: [0, 1.0], y: [0.4, 0]}
        rod:
          - {order: 2, value: [0, -1.0]}
        ''')
    for args in (('--dimensionless',), ('--config', CONFIG)):
        r = call(*args, '--duration', 10, '--forcing-file', f)
        err = r.stderr.strip()
        assert r.returncode == 2 and '\n' not in err and 'Traceback' not in err, err
        assert 'rod:' in err and '--robot rod' in err and r.stdout == ''
    rod = call_json('--dimensionless', '--robot', 'rod', '--duration', 10, '--forcing-file', f)
    assert rod['forcing']['rod'] == [{'order': 2, 'value': [0.0, -1.0]}]


# --------------------------------------------------------------------- node equivalence
_NODE_PARAMS = textwrap.dedent('''\
    import json, sys
    import rclpy
    from rclpy.node import Node
    from bd_ros import config
    rclpy.init(args=['--ros-args', '--params-file', sys.argv[1]])
    node = Node('dynamics_node', automatically_declare_parameters_from_overrides=True)
    names = {p.name for p in config.DYNAMICS_PARAMS}
    values = {n: node.get_parameter(n).value for n in names if node.has_parameter(n)}
    values = config.validate_values(config.DYNAMICS_PARAMS, values)
    robot = config.robot_from_values(values)
    print(json.dumps({'robot': {f: getattr(robot, f) for f in robot.__dataclass_fields__},
                      'values': values}))
    node.destroy_node()
    rclpy.shutdown()
    ''')


def test_same_file_gives_the_node_and_bd_sim_the_same_robot(tmp_path):
    """rclpy's own --params-file parsing (wildcard section merged, node section winning)
    yields the robot, forcing, model and initial pose that bd-sim simulates."""
    import ros_helpers as rh

    cfg = write(tmp_path, 'robot.yaml', '''\
        /**:
          ros__parameters:
            viscosity_pa_s: 2.0e-3
            use_sim_time: false
        dynamics_node:
          ros__parameters:
            robot_type: spring
            radius1_m: 20.0e-6
            radius2_m: 16.0e-6
            rest_length_m: 1.2e-3
            omega_rad_s: 100.0
            excess_mass_kg: 5.0e-12
            stiffness_n_m: 2.0e-5
            model: full
            forcing_a_m_s2: 150.0
            forcing_b_m_s2: -60.0
            initial_x_m: 1.0e-4
            initial_y_m: -2.0e-4
            initial_heading_rad: 0.7
        heading_controller_node:
          ros__parameters:
            radius1_m: 99.0e-6
        ''')
    with rh.domain_id_lease() as domain:
        node = subprocess.Popen([sys.executable, '-c', _NODE_PARAMS, str(cfg)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=rh.ros_env(domain))
        sim = start('--config', cfg, '--duration', 0.5, '--json')
        out, err = node.communicate(timeout=TIMEOUT)
        assert node.returncode == 0, err
    ros = json.loads(out)
    r = finish(sim)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    robot = {k: v for k, v in d['robot'].items() if k != 'groups'}
    assert robot == ros['robot']
    assert robot['viscosity_pa_s'] == 2.0e-3 and robot['radius1_m'] == 20.0e-6
    vals = ros['values']
    assert d['model'] == vals['model'] == 'full'
    assert (d['forcing']['a'], d['forcing']['b']) == (vals['forcing_a_m_s2'],
                                                      vals['forcing_b_m_s2'])
    assert d['initial'] == {'x': vals['initial_x_m'], 'y': vals['initial_y_m'],
                            'heading': vals['initial_heading_rad']}


# --------------------------------------------------------------------- warnings, progress
def test_validity_warnings_one_line_each_on_stderr():
    r = call('--dimensionless', '--delta', 0.3, '--eps', 0.3, '--duration', 10, '--json')
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 2, r.stderr
    assert all(line.startswith('bd-sim: warning:') for line in lines)
    assert any('delta' in line for line in lines) and any('m*|g|' in line for line in lines)
    d = json.loads(r.stdout)
    assert len(d['validity_problems']) == 2


def test_warns_when_the_dynamics_node_would_refuse_the_forcing():
    r = call('--config', CONFIG, '--a', 600, '--duration', 1, '--json')
    assert r.returncode == 0
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith('bd-sim: warning:')
    assert 'max_amplitude_m_s2' in lines[0]
    assert call('--config', CONFIG, '--a', 400, '--duration', 1).stderr == ''


def test_progress_only_on_stderr_for_long_full_runs():
    long_run = start('--dimensionless', '--model', 'full', '--duration', repr(TWO_PI * 12000),
                     '--json')
    short_run = start('--dimensionless', '--model', 'full', '--duration', 100, '--json')
    r_long, r_short = finish(long_run), finish(short_run)
    r_forced = call('--dimensionless', '--model', 'full', '--duration', 100, '--progress',
                    'always')
    for r in (r_long, r_short, r_forced):
        assert r.returncode == 0, r.stderr
    d = json.loads(r_long.stdout)                      # stdout is pure JSON
    assert d['end_time'] == pytest.approx(TWO_PI * 12000)
    # A tqdm bar (bd_ros.cli.common.progress_bar) on stderr only.
    assert 'bd-sim: full model' in r_long.stderr and '%|' in r_long.stderr
    assert r_short.stderr == ''
    json.loads(r_short.stdout)
    assert 'bd-sim: full model' in r_forced.stderr and '%' not in r_forced.stdout


# --------------------------------------------------------------------- bad input
BAD_CONFIGS = {
    'malformed.yaml': 'dynamics_node:\n  ros__parameters: [radius1_m: 1\n',
    'negative_radius.yaml': 'dynamics_node:\n  ros__parameters:\n    radius1_m: -1.0e-6\n',
    'overlap.yaml': 'dynamics_node:\n  ros__parameters:\n    rest_length_m: 3.0e-5\n',
    'no_section.yaml': 'other_node:\n  ros__parameters:\n    radius1_m: 1.0e-6\n',
    'bad_type.yaml': 'dynamics_node:\n  ros__parameters:\n    model: fast\n',
}
BAD_FORCING = {
    'f_malformed.yaml': 'harmonics: [{order: 1, x: [0, 1]\n',
    'f_order.yaml': 'harmonics:\n  - {order: 0, x: [1, 0], y: [0, 0]}\n',
    'f_missing.yaml': 'x: [1, 0]\n',
    'f_pair.yaml': 'harmonics:\n  - {order: 1, x: [1, 0, 2], y: [0, 0]}\n',
}
# (arguments, words the one-line message must contain)
BAD_INPUT = {
    'unknown flag': (['--bogus'], ['--bogus']),
    'bad model': (['--model', 'fast'], ['--model']),
    'non-finite flag': (['--a', 'nan'], ['--a']),
    'non-number flag': (['--b', 'x'], ['--b']),
    'zero duration': (['--duration', '0'], ['--duration']),
    'negative duration': (['--duration', '-5'], ['--duration']),
    'missing config': (['--config', '{tmp}/nope.yaml'], ['nope.yaml']),
    'malformed config': (['--config', '{tmp}/malformed.yaml'], ['malformed YAML']),
    'impossible radius': (['--config', '{tmp}/negative_radius.yaml'], ['radius1_m']),
    'overlapping spheres': (['--config', '{tmp}/overlap.yaml'], ['rest_length_m']),
    'no node section': (['--config', '{tmp}/no_section.yaml'], ['dynamics_node']),
    'bad model in config': (['--config', '{tmp}/bad_type.yaml'], ['model']),
    'negative stiffness': (['--stiffness', '-1'], ['stiffness']),
    'rod amplitude too large': (['--robot', 'rod', '--rod-amplitude', '0.01'],
                                ['rod_amplitude']),
    'malformed forcing': (['--forcing-file', '{tmp}/f_malformed.yaml'], ['malformed YAML']),
    'forcing order 0': (['--forcing-file', '{tmp}/f_order.yaml'], ['order']),
    'forcing without harmonics': (['--forcing-file', '{tmp}/f_missing.yaml'], ['harmonics']),
    'forcing bad pair': (['--forcing-file', '{tmp}/f_pair.yaml'], ['x']),
    'missing forcing': (['--forcing-file', '{tmp}/none.yaml'], ['none.yaml']),
    'forcing and a': (['--forcing-file', '{tmp}/f_order.yaml', '--a', '1'], ['--forcing-file']),
    'radii not summing to 2': (['--dimensionless', '--R1', '1.2', '--R2', '0.5'], ['R1 + R2']),
    'delta >= 1': (['--dimensionless', '--delta', '1.5'], ['delta']),
    'negative k': (['--dimensionless', '--k', '-0.1'], ['k']),
    'rod with eps 0': (['--dimensionless', '--robot', 'rod', '--eps', '0'], ['eps']),
    'config with dimensionless': (['--dimensionless', '--config', str(CONFIG)], ['--config']),
    'stiffness with dimensionless': (['--dimensionless', '--stiffness', '1e-5'],
                                     ['--stiffness']),
    'group without dimensionless': (['--eps', '0.1'], ['--eps']),
}


@pytest.fixture(scope='module')
def bad_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp('bad')
    for name, text in {**BAD_CONFIGS, **BAD_FORCING}.items():
        (tmp / name).write_text(text)
    return tmp


def check_one_line_error(r: subprocess.CompletedProcess, words) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ''
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith('bd-sim: error: ')
    assert 'Traceback' not in r.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.mark.parametrize('case', list(BAD_INPUT))
def test_bad_input_exits_nonzero_with_one_line(bad_dir, case):
    args, words = BAD_INPUT[case]
    check_one_line_error(call(*[a.format(tmp=bad_dir) for a in args]), words)


def test_bad_input_through_the_installed_script(bad_dir):
    """The console script's exit status and stderr, for a failure in argparse and one in a
    rule of the core (the others take the same path: see the in-process cases above)."""
    cases = ['unknown flag', 'overlapping spheres']
    procs = [start(*[a.format(tmp=bad_dir) for a in BAD_INPUT[c][0]]) for c in cases]
    for c, proc in zip(cases, procs):
        check_one_line_error(finish(proc), BAD_INPUT[c][1])


def test_help_explains_units():
    r = run('--help')
    assert r.returncode == 0
    for text in ('--dimensionless', '1/omega', '--forcing-file', '--compare', '--duration'):
        assert text in r.stdout


def test_cli_module_imports_no_ros():
    code = ('import sys, bd_ros.cli.sim, bd_ros.config, bd_ros.core.world.simulator; '
            'bad = [m for m in sys.modules if m.split(".")[0] == "rclpy" '
            'or m.split(".")[0].endswith("_msgs")]; print(bad); sys.exit(1 if bad else 0)')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       timeout=TIMEOUT)
    assert r.returncode == 0, r.stdout + r.stderr
