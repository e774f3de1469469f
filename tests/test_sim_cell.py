"""``bd-sim --config CELL.yaml``: a fluid cell offline, one summary per robot."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.simulator import Simulator
from ros_helpers import bd_sim_in_process as call

CELL_YAML = Path(__file__).resolve().parent.parent / 'config' / 'cell.yaml'
_BUILD = ('robot_type', 'radius1_m', 'radius2_m', 'rest_length_m', 'excess_mass_kg',
          'rod_amplitude_m', 'viscosity_pa_s', 'omega_rad_s')


def robots_of(path: Path) -> dict:
    """Each robot's build, stiffness scale and start, read from the file by hand (the
    top-level value wherever the robot gives none)."""
    top = yaml.safe_load(path.read_text())['/**/dynamics_node']['ros__parameters']
    out = {}
    for name in top['robots']:
        own = {**top, **top.get(name, {})}
        build = RobotParams(**{k: own[k] for k in _BUILD if k in own})
        pose = tuple(own.get(k, 0.0) for k in ('initial_x_m', 'initial_y_m',
                                                'initial_heading_rad'))
        out[name] = (build, own.get('stiffness_scale', 1.0), pose)
    return out, top


def test_each_robot_of_the_shipped_cell_as_the_core_runs_it_alone():
    res = call('--config', CELL_YAML, '--duration', '200', '--json')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    robots, top = robots_of(CELL_YAML)
    assert [r['name'] for r in doc['robots']] == list(robots)
    assert len({r['regime'] for r in doc['robots']}) >= 1 and len(robots) == 3
    a, b, k = top['forcing_a_m_s2'], top['forcing_b_m_s2'], top['stiffness_n_m']
    assert doc['forcing'] == {'a': a, 'b': b, 'stiffness': k}
    for r in doc['robots']:
        build, scale, pose = robots[r['name']]
        third = scale * k if build.robot_type == 'spring' else build.rod_amplitude_m
        sim = Simulator(build, forcing=(a, b, third), pose=pose)
        sim.advance(200.0)
        x, y, h = sim.pose
        dist = math.hypot(x - pose[0], y - pose[1])
        assert dist > 1e-6
        assert math.hypot(r['final']['x'] - x, r['final']['y'] - y) < 1e-9 * dist
        assert abs(math.remainder(r['final']['heading'] - h, 2 * math.pi)) < 1e-9
        pr = sim.prediction()
        assert r['regime'] == pr.regime
        assert [s['heading'] for s in r['rectilinear_states']] == pytest.approx(
            [s.heading_rad for s in pr.states], abs=1e-12)
        assert r['stiffness'] == (scale * k)
    # Three builds, three different courses under the one forcing.
    courses = [math.atan2(*r['mean_velocity'][::-1]) for r in doc['robots']]
    assert min(abs(math.remainder(p - q, 2 * math.pi))
               for i, p in enumerate(courses) for q in courses[i + 1:]) > 0.1


def test_plain_text_names_every_robot():
    res = call('--config', CELL_YAML, '--duration', '50')
    assert res.returncode == 0, res.stderr
    for name in ('soft', 'stiff', 'rod'):
        assert any(line.split()[:1] == [name] for line in res.stdout.splitlines()), res.stdout


def test_a_close_pair_is_reported(tmp_path):
    doc = yaml.safe_load(CELL_YAML.read_text())
    doc['/**/dynamics_node']['ros__parameters']['stiff']['initial_x_m'] = 5e-4
    f = tmp_path / 'near.yaml'
    f.write_text(yaml.safe_dump(doc))
    out = json.loads(call('--config', f, '--duration', '1', '--json').stdout)
    assert [p['robots'] for p in out['close_pairs_at_end']] == [['soft', 'stiff']]
    assert 'soft and stiff end' in call('--config', f, '--duration', '1').stdout


@pytest.mark.parametrize('edit, flags, reason', [
    (None, ['--heading', '1'], '--heading describes one robot'),
    (None, ['--compare'], '--compare cannot be combined with a cell'),
    (('ghost', {'radius1_m': 1e-5}), [], "ghost.radius1_m: unknown robot 'ghost'"),
    (('rod', {'rest_length_m': 1e-5}), [], 'bad.yaml: robot rod: rest_length_m must exceed'),
    (('stiff', {'radius1_m': -1.0}), [], 'stiff.radius1_m'),
])
def test_bad_cells_exit_2_with_one_line(tmp_path, edit, flags, reason):
    doc = yaml.safe_load(CELL_YAML.read_text())
    if edit:
        doc['/**/dynamics_node']['ros__parameters'].setdefault(edit[0], {}).update(edit[1])
    f = tmp_path / 'bad.yaml'
    f.write_text(yaml.safe_dump(doc))
    res = call('--config', f, *flags)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and reason in res.stderr, res.stderr
