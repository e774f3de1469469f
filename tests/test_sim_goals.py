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


# --- --log: the run as the nodes' cell log -----------------------------------------------------

#: Goals some 30 um from the starts of CELL: reached in under 200 simulated seconds.
NEAR_GOALS = {'r1': [20.0e-6, 25.0e-6], 'r2': [40.0e-6, -20.0e-6]}


@pytest.fixture(scope='module')
def logged(tmp_path_factory):
    """``(config, goals file, JSON summary, bag directory)`` of one run with ``--log``."""
    d = tmp_path_factory.mktemp('goals_log')
    cfg, goals, log = d / 'cell.yaml', d / 'goals.yaml', d / 'run'
    cfg.write_text(yaml.safe_dump(CELL))
    goals.write_text(yaml.safe_dump(NEAR_GOALS))
    res = bd_sim_in_process('--config', cfg, '--goals', goals, '--log', log, '--json')
    assert res.returncode == 0, res.stderr
    return str(cfg), str(goals), json.loads(res.stdout), log


def _xy(pose_array) -> list[tuple[float, float]]:
    return [(p['position']['x'], p['position']['y']) for p in pose_array['poses']]


def test_the_log_holds_the_run_the_summary_gives(logged):
    from bd_ros import logio
    cfg, _, doc, log = logged
    assert doc['status'] == 'reached' and doc['log'] == str(log)
    reader = logio.LogReader(log)
    poses = list(reader.decoded('/poses'))
    # One PoseArray per dynamics tick (update_rate_hz 1): the first update's to the end.
    assert len(poses) == round(doc['simulated_time']) + 1
    assert (poses[-1][0].log_time_ns - poses[0][0].log_time_ns) / 1e9 == doc['simulated_time']
    assert all(d['header']['frame_id'] == 'odom' for _, d in poses)
    last = _xy(poses[-1][1])
    (goals_msg,) = [d for _, d in reader.decoded('/goals')]
    assert _xy(goals_msg) == [tuple(NEAR_GOALS[n]) for n in ('r1', 'r2')]
    for i, r in enumerate(doc['robots']):
        assert last[i] == (r['final']['x'], r['final']['y'])
        gx, gy = NEAR_GOALS[r['name']]
        assert math.hypot(last[i][0] - gx, last[i][1] - gy) == pytest.approx(r['distance'],
                                                                             abs=1e-15)
    # The log changes nothing of the run: the core's loop without it ends at the same poses.
    loop = ScheduleLoop(load_params_file(cfg, 'dynamics_node'),
                        planner_from_values(load_params_file(cfg, 'cell_controller_node')),
                        horizon_s=10.0, retry_s=1.0)
    ref = loop.run([tuple(NEAR_GOALS['r1']), tuple(NEAR_GOALS['r2'])], 20000.0)
    assert [tuple(p[:2]) for p in ref.poses] == last and ref.updates == doc['updates']
    counts = reader.counts()
    assert counts['/cell_controller_node/status'] == doc['updates']
    assert counts['/forcing_schedule'] == doc['updates'] - 1 and counts['/forcing_applied'] > 1
    statuses = [json.loads(d['data']) for _, d in reader.decoded('/cell_controller_node/status')]
    assert statuses[-1]['mode'] == 'reached'
    meta = reader.metadata
    assert meta[logio.RUN_CONFIG_PREFIX + 'dynamics_node']['robots'] == ['r1', 'r2']
    assert meta[logio.RUN_CONFIG_PREFIX + 'cell_controller_node']['goal_tolerance_m'] == 2.0e-6
    assert meta[logio.RECORDER_METADATA]['goals'] == NEAR_GOALS


def test_independent_readers_decode_the_log(logged):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    _, _, doc, log = logged
    final = [(r['final']['x'], r['final']['y']) for r in doc['robots']]
    with AnyReader([log]) as reader:
        conns = [c for c in reader.connections if c.topic == '/poses']
        *_, (c, _, raw) = reader.messages(connections=conns)
        msg = reader.deserialize(raw, c.msgtype)
    assert [(p.position.x, p.position.y) for p in msg.poses] == final
    got = [m for m in read_ros2_messages(str(next(log.glob('*.mcap'))))
           if m.channel.topic in ('/poses', '/goals')]
    assert [(p.position.x, p.position.y) for p in got[-1].ros_msg.poses] == final
    goals = [m.ros_msg for m in got if m.channel.topic == '/goals']
    assert [(p.position.x, p.position.y) for p in goals[0].poses] == [tuple(g) for g in
                                                                      NEAR_GOALS.values()]


def test_bd_report_and_bd_log_read_the_log(logged, tmp_path):
    import contextlib
    import io
    from bd_ros.cli import log as bd_log
    from bd_ros.cli import report
    _, _, doc, log = logged
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = report.main([str(log), '--out', str(tmp_path), '--json', str(tmp_path / 'r.json')])
    assert code == 0, out.getvalue()
    assert (tmp_path / 'trajectory.png').stat().st_size > 10_000
    assert (tmp_path / 'forcing.png').is_file()
    rep = json.loads((tmp_path / 'r.json').read_text())
    for r, mine in zip(rep['cell']['robots'], doc['robots']):
        assert r['name'] == mine['name'] and r['goal_m'] == mine['goal']
        assert r['final_distance_to_goal_m'] == pytest.approx(mine['distance'], abs=1e-15)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert bd_log.main(['info', str(log)]) == 0
    assert 'bd_ros.run_config.cell_controller_node' in out.getvalue()


def test_an_unwritable_log_fails_at_start_and_writes_nothing(files, tmp_path):
    cfg, goals = files
    afile = tmp_path / 'afile'
    afile.write_text('x')
    for target in (afile / 'run', tmp_path / 'missing' / 'run', afile / 'run.mcap',
                   '/proc/bd_ros_goals_log'):
        res = bd_sim_in_process('--config', cfg, '--goals', goals, '--log', target)
        assert res.returncode == 2 and res.stdout == '', target
        assert res.stderr.startswith('bd-sim: error: cannot ') and \
            len(res.stderr.splitlines()) == 1, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['afile', 'cell.yaml', 'goals.yaml']
    res = bd_sim_in_process('--config', cfg, '--log', tmp_path / 'x')
    assert res.returncode == 2 and '--log writes a --goals run only' in res.stderr
    assert not (tmp_path / 'x').exists()
