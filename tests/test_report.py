"""bd-report: its numbers against logs whose answer is known, and against a recorded run."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import cdr_messages as cdr
import ros_helpers as rh
from bd_ros import logio
from bd_ros.cli import report

SPEED = 3e-6          # m/s
COURSE = 0.7          # rad
RATE = 50.0           # Hz
DURATION = 4.0        # s
GOALS = (0.5, -0.3)   # rad, the second from DURATION / 2


def heading_at(t: float) -> float:
    """Linear ramp that reaches each goal exactly at the end of its half."""
    half = DURATION / 2
    if t < half:
        return GOALS[0] * t / (half - 1 / RATE)
    return GOALS[0] + (GOALS[1] - GOALS[0]) * (t - half) / (half - 1 / RATE)


@pytest.fixture(scope='module')
def known_log(tmp_path_factory):
    """Straight line at SPEED along COURSE; heading goals GOALS; logged robot configuration."""
    path = tmp_path_factory.mktemp('report') / 'known'
    w = logio.LogWriter(path)
    ch = {t: cdr.add_topic(w, t, ty) for t, ty in (
        ('/pose', 'geometry_msgs/msg/PoseStamped'), ('/heading_goal', 'std_msgs/msg/Float64'),
        ('/course_goal', 'std_msgs/msg/Float64'), ('/forcing', 'std_msgs/msg/Float64MultiArray'),
        ('/heading_controller_node/status', 'std_msgs/msg/String'))}
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node',
                   {'radius1_m': 1.3e-6, 'radius2_m': 0.7e-6, 'rest_length_m': 3e-6,
                    'model': 'averaged'})
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'heading_controller_node',
                   {'heading_tolerance_rad': 0.01})
    t0 = 5 * 10**9
    n = int(DURATION * RATE)
    for i in range(n):
        t = i / RATE
        tn = t0 + round(t * 1e9)
        h = heading_at(t)
        w.write(ch['/pose'], cdr.serialize('geometry_msgs/msg/PoseStamped', {'pose': {
            'position': {'x': SPEED * t * math.cos(COURSE), 'y': SPEED * t * math.sin(COURSE)},
            'orientation': {'z': math.sin(h / 2), 'w': math.cos(h / 2)}}}), tn)
        if i % 10 == 0:
            goal = GOALS[0] if t < DURATION / 2 else GOALS[1]
            w.write(ch['/heading_goal'], cdr.serialize('std_msgs/msg/Float64', {'data': goal}),
                    tn)
            w.write(ch['/course_goal'], cdr.serialize('std_msgs/msg/Float64', {'data': COURSE}),
                    tn)
            w.write(ch['/forcing'], cdr.serialize('std_msgs/msg/Float64MultiArray',
                                                  {'data': [20.0 + t, 8.0 - t, 1e-6]}), tn)
            w.write(ch['/heading_controller_node/status'], cdr.serialize(
                'std_msgs/msg/String',
                {'data': json.dumps({'phi0': h + 0.05, 'mode': 'heading'})}), tn)
    w.close()
    return path


def test_numbers_of_a_known_run(known_log):
    a = report.analyse(logio.LogReader(known_log))
    n = int(DURATION * RATE)
    span = (n - 1) / RATE
    assert a.duration_s == pytest.approx(span, abs=1e-9)
    counts = {t['name']: t['count'] for t in a.topics}
    assert counts == {'/pose': n, '/heading_goal': n // 10, '/course_goal': n // 10,
                      '/forcing': n // 10, '/heading_controller_node/status': n // 10}
    rates = {t['name']: t['rate_hz'] for t in a.topics}
    assert rates['/pose'] == pytest.approx(RATE, rel=1e-9)
    assert rates['/forcing'] == pytest.approx(RATE / 10, rel=1e-9)
    assert a.distance_m == pytest.approx(SPEED * span, rel=1e-9)
    assert a.mean_speed_m_s == pytest.approx(SPEED, rel=1e-9)
    assert [g.goal_rad for g in a.heading_goals] == list(GOALS)
    for g in a.heading_goals:
        assert g.reached_rad == pytest.approx(g.goal_rad, abs=1e-9)
        assert g.within_tolerance
    assert a.heading_goals[0].end_s == pytest.approx(DURATION / 2, abs=1e-9)
    assert len(a.course_goals) == 1
    assert a.course_goals[0].reached_rad == pytest.approx(COURSE, abs=1e-9)
    assert a.heading_tolerance_rad == 0.01
    assert a.robot['radius1_m'] == 1.3e-6 and a.robot['model'] == 'averaged'
    assert np.allclose(a.phi0.values['phi0_rad'][:3],
                       [heading_at(i / 5) + 0.05 for i in range(3)])
    assert a.forcing.values['a_m_s2'][1] == pytest.approx(20.2)


def test_a_heading_not_reached_is_flagged(tmp_path):
    w = logio.LogWriter(tmp_path / 'miss')
    cp = cdr.add_topic(w, '/pose', 'geometry_msgs/msg/PoseStamped')
    cg = cdr.add_topic(w, '/heading_goal', 'std_msgs/msg/Float64')
    w.write(cg, cdr.serialize('std_msgs/msg/Float64', {'data': 3.0}), 10**9)
    for i in range(10):
        w.write(cp, cdr.serialize('geometry_msgs/msg/PoseStamped', {'pose': {  # heading 0
            'position': {'x': i * 1e-6}, 'orientation': {'w': 1.0}}}), 10**9 + i * 10**8)
    w.close()
    a = report.analyse(logio.LogReader(tmp_path / 'miss'))
    (g,) = a.heading_goals
    assert g.error_rad == pytest.approx(-3.0) and not g.within_tolerance
    assert 'no' in report.format_table(a).splitlines()[-1]


def test_cli_writes_table_json_and_readable_plots(known_log, tmp_path, capsys):
    out = tmp_path / 'plots'
    assert report.main([str(known_log), '--out', str(out), '--json',
                        str(tmp_path / 'r.json')]) == 0
    text = capsys.readouterr().out
    assert 'distance travelled' in text and '/pose' in text and 'heading goals' in text
    doc = json.loads((tmp_path / 'r.json').read_text())
    assert doc['distance_m'] == pytest.approx(SPEED * (DURATION * RATE - 1) / RATE, rel=1e-9)
    for name in ('trajectory.png', 'heading.png', 'forcing.png'):
        data = (out / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000, name


def test_report_of_a_recorded_run_agrees_with_the_log(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    with rh.domain_id_lease() as domain:
        rh.record_fake_run(domain, tmp_path / 'run', count=100)
    res = subprocess.run([sys.executable, '-m', 'bd_ros.cli.report', str(tmp_path / 'run'),
                          '--json', str(tmp_path / 'r.json')], capture_output=True, text=True,
                         timeout=120, cwd=rh.REPO_ROOT)
    assert res.returncode == 0, res.stderr
    doc = json.loads((tmp_path / 'r.json').read_text())
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / 'run') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        xy = np.array([(m.pose.position.x, m.pose.position.y) for m in (
            store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
            if c.topic == '/pose')])
        times = [t for c, t, _ in reader.messages() if c.topic == '/pose']
        duration = (reader.end_time - reader.start_time) / 1e9
    assert {t['name']: t['count'] for t in doc['topics']} == counts
    distance = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    assert doc['distance_m'] == pytest.approx(distance, rel=1e-12)
    assert doc['mean_speed_m_s'] == pytest.approx(distance / ((times[-1] - times[0]) / 1e9),
                                                  rel=1e-9)
    # The recorder's log times are not the fake's clock, but close: 50 Hz within 20%.
    pose_rate = next(t['rate_hz'] for t in doc['topics'] if t['name'] == '/pose')
    assert 40 < pose_rate < 60
    # reader.end_time is one past the last message (rosbags convention)
    assert doc['duration_s'] == pytest.approx(duration, abs=2e-9)
    assert [round(g['goal_rad'], 12) for g in doc['heading_goals']] == list(rh.FAKE_HEADING_GOALS)
    for name in ('trajectory.png', 'heading.png', 'forcing.png'):
        assert (tmp_path / 'run_report' / name).stat().st_size > 20_000


def test_bad_logs_one_line_and_exit_2(tmp_path, known_log):
    data = next(known_log.glob('*.mcap')).read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:-40])
    (tmp_path / 'empty.mcap').write_bytes(b'')
    for target in (tmp_path / 'missing', tmp_path / 'cut.mcap', tmp_path / 'empty.mcap'):
        res = subprocess.run([sys.executable, '-m', 'bd_ros.cli.report', str(target)],
                             capture_output=True, text=True, timeout=60, cwd=rh.REPO_ROOT)
        err = res.stderr.strip()
        assert res.returncode == 2 and err.startswith('bd-report: error:') and '\n' not in err
    assert not (tmp_path / 'cut_report').exists()
