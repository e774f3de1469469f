"""``bd-sim --config CELL.yaml --goals GOALS.yaml``: the cell and its controller in one process.

Its answer is checked against the poses of the loop it runs, rebuilt here independently of the
CLI (the core's ScheduleLoop from the same file), and against the goals; bad goal files give a
one-line error and exit 2.
"""
from __future__ import annotations

import json
import math

import pytest
import yaml

from bd_ros.config import load_params_file
from bd_ros.core.loops.cell_controller import planner_from_values
from bd_ros.core.loops.ensemble_loop import ScheduleLoop
from ros_helpers import bd_sim_in_process

pytestmark = pytest.mark.timeout(120)

UM = 1e-6
#: Two robots differing in their springs, three times the shipped excess mass (nine times as
#: fast: the run needs a ninth of the simulated time), goals about 300 um apart.
CELL = {
    'dynamics_node': {'ros__parameters': {
        'robots': ['r1', 'r2'], 'excess_mass_kg': 2.4e-11, 'update_rate_hz': 1.0,
        'r1': {'initial_heading_rad': 0.3},
        'r2': {'stiffness_scale': 2.0, 'initial_x_m': 50.0e-6, 'initial_heading_rad': 0.3}}},
    'cell_controller_node': {'ros__parameters': {
        'robots': ['r1', 'r2'], 'excess_mass_kg': 2.4e-11, 'control_rate_hz': 1.0,
        'goal_tolerance_m': 2.0e-6, 'r2': {'stiffness_scale': 2.0}}},
}
GOALS = {'r1': [110.0e-6, 130.0e-6], 'r2': [-60.0e-6, -110.0e-6]}


@pytest.fixture()
def files(tmp_path):
    cfg, goals = tmp_path / 'cell.yaml', tmp_path / 'goals.yaml'
    cfg.write_text(yaml.safe_dump(CELL))
    goals.write_text(yaml.safe_dump(GOALS))
    return str(cfg), str(goals)


def test_the_robots_reach_their_goals_as_the_nodes_loop_does(files):
    cfg, goals = files
    res = bd_sim_in_process('--config', cfg, '--goals', goals, '--json')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc['status'] == 'reached' and doc['reached'] is True
    loop = ScheduleLoop(load_params_file(cfg, 'dynamics_node'),
                        planner_from_values(load_params_file(cfg, 'cell_controller_node')),
                        horizon_s=10.0, retry_s=1.0)
    ref = loop.run([tuple(GOALS['r1']), tuple(GOALS['r2'])], 20000.0)
    assert doc['simulated_time'] == ref.time_s == doc['time_to_goals']
    for i, r in enumerate(doc['robots']):
        gx, gy = GOALS[r['name']]
        d = math.hypot(r['final']['x'] - gx, r['final']['y'] - gy)
        assert r['distance'] == pytest.approx(d, abs=1e-15) and d <= 2.0e-6
        assert r['final']['x'] == ref.poses[i, 0] and r['final']['y'] == ref.poses[i, 1]
        assert r['reached'] and 0 < r['first_within_s'] <= doc['simulated_time']
    assert doc['updates'] == ref.updates
    assert 0 < doc['closest_approach'] <= 50e-6
    text = bd_sim_in_process('--config', cfg, '--goals', goals)
    assert text.returncode == 0 and text.stdout.startswith('reached after')


@pytest.mark.parametrize('goals, why', [
    ({'r9': [0.0, 0.0]}, "no robot 'r9' in the cell"),
    ({'r1': [0.0]}, 'a goal is [x_m, y_m]'),
    ({'r1': ['a', 0.0]}, 'a goal is [x_m, y_m]'),
    ([1, 2], 'maps robot names'),
])
def test_bad_goal_files_are_one_line_errors(files, tmp_path, goals, why):
    cfg, _ = files
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(goals))
    res = bd_sim_in_process('--config', cfg, '--goals', str(bad))
    assert res.returncode == 2 and why in res.stderr and len(res.stderr.splitlines()) == 1
    assert res.stdout == ''


def test_goals_need_a_cell_with_its_controller(files, tmp_path):
    _, goals = files
    res = bd_sim_in_process('--config', 'config/bd_ros.yaml', '--goals', goals)
    assert res.returncode == 2 and 'names no robots' in res.stderr
    res = bd_sim_in_process('--config', files[0], '--goals', goals, '--a', '100')
    assert res.returncode == 2 and '--a cannot be combined with --goals' in res.stderr
