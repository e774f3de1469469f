"""``bd-sim --config CELL.yaml``: a fluid cell offline, one summary per robot."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bd_ros.config import load_params_file
from bd_ros.core.loops.cell_controller import planner_from_values
from bd_ros.core.model.params import RobotParams
from bd_ros.core.world.proximity import closest_pair
from bd_ros.core.world.simulator import Simulator
from ros_helpers import bd_sim_in_process as call

CELL_YAML = Path(__file__).resolve().parent.parent / 'config' / 'cell.yaml'
TEN_YAML = CELL_YAML.with_name('cell_ten.yaml')
TEN_GOALS = CELL_YAML.with_name('cell_ten_goals.yaml')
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


def test_the_shipped_ten_robot_cell_is_physical_and_steerable_apart():
    """config/cell_ten.yaml: both nodes' sections load, the controller's model is the true
    builds, the steering ratios differ by a fifth or more, starts and goals stay two robot
    lengths apart and every goal is 0.3 to 1 mm from its start."""
    robots, _ = robots_of(TEN_YAML)
    assert len(robots) == 10
    dyn = load_params_file(str(TEN_YAML), 'dynamics_node')
    planner = planner_from_values(load_params_file(str(TEN_YAML), 'cell_controller_node'))
    assert planner.names == dyn['robots'] == list(robots)
    for model, (build, scale, _) in zip(planner.model.robots, robots.values()):
        assert model.stiffness_scale == scale
        assert dataclasses.replace(model.params, stiffness_n_m=build.stiffness_n_m) == build
    ratios = np.sort(planner.model.K_per_stiffness)
    assert np.all(ratios[1:] / ratios[:-1] > 1.2)
    length = max(b.rest_length_m for b, _, _ in robots.values())
    starts = np.array([pose[:2] for _, _, pose in robots.values()])
    goals = yaml.safe_load(TEN_GOALS.read_text())
    goals = np.array([goals[name] for name in robots])
    assert closest_pair(starts)[2] >= 2 * length and closest_pair(goals)[2] >= 2 * length
    away = np.hypot(*(goals - starts).T)
    assert np.all((away >= 3e-4) & (away <= 1e-3))
    res = call('--config', TEN_YAML, '--duration', '10', '--json')
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)['close_pairs_at_end'] == []
