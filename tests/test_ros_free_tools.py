"""The log tools run where rclpy and every ROS message package are unimportable."""
from __future__ import annotations

import json
import math
import shutil
import sys

import pytest

import cdr_messages as cdr
import ros_free
from bd_ros import logio

RATE_HZ = 20.0
COUNT = 60
SPEED = 2e-6      # m/s along +x


@pytest.fixture(scope='module')
def log(tmp_path_factory):
    """A bag of a straight run with a heading goal and the dynamics node's configuration,
    written without rclpy and in chunks of 0.5 s (so a cut leaves whole chunks)."""
    path = tmp_path_factory.mktemp('ros_free') / 'run'
    w = logio.LogWriter(path, chunk_duration_s=0.5)
    pose = cdr.add_topic(w, '/pose', 'geometry_msgs/msg/PoseStamped')
    goal = cdr.add_topic(w, '/heading_goal', 'std_msgs/msg/Float64')
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node',
                   {'radius1_m': 1.3e-6, 'radius2_m': 0.7e-6, 'rest_length_m': 3e-6,
                    'model': 'averaged'})
    heading = math.pi / 2
    w.write(goal, cdr.serialize('std_msgs/msg/Float64', {'data': heading}), 10**9)
    for i in range(COUNT):
        t = i / RATE_HZ
        w.write(pose, cdr.serialize('geometry_msgs/msg/PoseStamped', {
            'header': {'stamp': {'sec': 1 + int(t), 'nanosec': round((t % 1) * 1e9)},
                       'frame_id': 'odom'},
            'pose': {'position': {'x': SPEED * t},
                     'orientation': {'z': math.sin(heading / 2), 'w': math.cos(heading / 2)}}}),
            10**9 + round(t * 1e9))
    w.close()
    return path


def test_the_blocker_blocks_ros(tmp_path):
    for module in ('rclpy', 'geometry_msgs.msg', 'rosidl_runtime_py', 'builtin_interfaces.msg'):
        proc = ros_free.run(tmp_path, sys.executable, '-c', f'import {module}')
        assert proc.returncode != 0 and 'blocked' in proc.stderr, module
    proc = ros_free.run(tmp_path, sys.executable, '-c', 'import yaml, mcap, bd_ros.logio')
    assert proc.returncode == 0, proc.stderr


def test_bd_log_info(tmp_path, log):
    proc = ros_free.run(tmp_path, 'bd-log', 'info', str(log))
    assert proc.returncode == 0, proc.stderr
    assert f'messages:  {COUNT + 1}' in proc.stdout
    assert '/pose' in proc.stdout and 'geometry_msgs/msg/PoseStamped' in proc.stdout
    assert 'bd_ros.run_config.dynamics_node' in proc.stdout


def test_bd_log_repair(tmp_path, log):
    cut = tmp_path / 'cut'
    shutil.copytree(log, cut)
    (cut / 'metadata.yaml').unlink()
    f = next(cut.glob('*.mcap'))
    full = logio.LogReader(log)
    whole_chunks = [c for c in full.chunks if c.offset + c.length < full.chunks[-1].offset]
    f.write_bytes(f.read_bytes()[:full.chunks[-1].offset + 20])   # inside the last chunk
    proc = ros_free.run(tmp_path, 'bd-log', 'info', str(cut))
    assert proc.returncode == 2 and 'bd-log repair' in proc.stderr, proc.stderr
    proc = ros_free.run(tmp_path, 'bd-log', 'repair', str(cut))
    assert proc.returncode == 0 and 'repaired' in proc.stdout, proc.stderr
    kept = sum(1 for m in full.messages() if m.log_time_ns <= whole_chunks[-1].end_ns)
    assert logio.LogReader(cut).message_count == kept > 0
    assert (cut / 'metadata.yaml').is_file()


def test_bd_report(tmp_path, log):
    out = tmp_path / 'report'
    proc = ros_free.run(tmp_path, 'bd-report', str(log), '--out', str(out), '--json',
                        str(tmp_path / 'r.json'))
    assert proc.returncode == 0, proc.stderr
    numbers = json.loads((tmp_path / 'r.json').read_text())
    assert numbers['message_count'] == COUNT + 1
    assert list(out.glob('*.png'))
