"""A fluid cell's run recorded, replayed and reported: real processes, real DDS on loopback.

One live run of a three-robot cell (``config/cell.yaml``'s robots, faster) is recorded twice: by
a recorder with its default topics (which name no robot) and by one given a pattern of topic
names. The first log is re-simulated (``bd-sim --forcing-from``), reported (``bd-report``) and
republished (``replay_node``).
"""
from __future__ import annotations

import json
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml

import rclpy  # noqa: E402

import ros_helpers as rh  # noqa: E402
from bd_ros import conversions as conv  # noqa: E402
from bd_ros import logio  # noqa: E402

CELL_YAML = Path(__file__).resolve().parent.parent / 'config' / 'cell.yaml'
EXACT = 1e-9        # m and rad: what the replay reproduces


def _call(module: str, *args) -> 'rh.subprocess.CompletedProcess':
    import subprocess
    return subprocess.run([sys.executable, '-m', module, *map(str, args)], capture_output=True,
                          text=True, timeout=120, env=rh.ros_env(0))


@pytest.fixture(scope='module')
def logs(tmp_path_factory):
    """(default log, pattern log) of one cell run under two forcing commands."""
    tmp = tmp_path_factory.mktemp('cell_log')
    doc = yaml.safe_load(CELL_YAML.read_text())
    params = doc['/**/dynamics_node']['ros__parameters']
    params.update(excess_mass_kg=8e-11, forcing_a_m_s2=0.0, forcing_b_m_s2=0.0)
    params_file = tmp / 'cell.yaml'
    params_file.write_text(yaml.safe_dump({'dynamics_node': {'ros__parameters': params}}))
    out, out_pattern = tmp / 'run', tmp / 'run_pattern'
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    with rh.domain_id_lease() as domain:
        env = rh.ros_env(domain)
        rec = rh.Proc(rh.python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p',
                                       f'output:={out}'), env=env)
        rec2 = rh.Proc(rh.python_module(
            'bd_ros.nodes.recorder_node', '--ros-args', '-r', '__node:=recorder_pattern', '-p',
            f'output:={out_pattern}', '-p', "topics:=['re:/soft/.*', forcing_applied]",
            '-p', 'query_nodes:=[]'), env=env)
        node = rh.Proc([exe, '--ros-args', '--params-file', str(params_file)], env=env)
        procs = [rec, rec2, node]
        try:
            for what in ('recording /poses', 'recording /forcing_applied',
                         'stored the parameters of /dynamics_node'):
                rh.wait_for_output(rec, what, timeout=30)
            for what in ('recording /soft/pose', 'recording /soft/odom'):
                rh.wait_for_output(rec2, what, timeout=30)
            from rclpy.signals import SignalHandlerOptions
            context = rclpy.Context()
            rclpy.init(context=context, domain_id=domain,
                       signal_handler_options=SignalHandlerOptions.NO)
            client = rclpy.create_node('cell_log_client', context=context)
            try:
                pub = client.create_publisher(type(conv.forcing_to_msg(0, 0, 0)), 'forcing', 10)
                rh.wait_for(lambda: pub.get_subscription_count() >= 2, timeout=20,
                            what='the node and the recorder subscribed to forcing')
                pub.publish(conv.forcing_to_msg(-80.0, 50.0, 9.5e-6))
                time.sleep(1.5)
                pub.publish(conv.forcing_to_msg(130.0, 52.0, 9.5e-6))
                time.sleep(2.0)
            finally:
                client.destroy_node()
                context.try_shutdown()
            for p in (rec, rec2, node):
                p.send_signal(signal.SIGINT)
                assert p.wait(timeout=15) == 0, p.describe()
        finally:
            for p in procs:
                p.__exit__(None, None, None)
    return out, out_pattern


def test_the_default_recorder_records_the_cell_without_naming_robots(logs):
    out, out_pattern = logs
    reader = logio.LogReader(out)
    counts = reader.counts()
    assert counts['/poses'] > 150 and counts['/forcing_applied'] >= 3
    meta = reader.metadata[logio.RUN_CONFIG_PREFIX + 'dynamics_node']
    assert meta['robots'] == ['soft', 'stiff', 'rod']
    assert meta['stiff.stiffness_scale'] == 2.0 and meta['rod.robot_type'] == 'rod'
    pattern = logio.LogReader(out_pattern).counts()
    assert {'/soft/pose', '/soft/twist', '/soft/odom'} <= set(pattern)
    assert not any(t.startswith(('/stiff', '/rod')) for t in pattern)


def test_the_cell_log_replays_robot_by_robot(logs):
    res = rh.bd_sim_in_process('--forcing-from', logs[0], '--json')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert [r['name'] for r in doc['robots']] == ['soft', 'stiff', 'rod']
    assert len(doc['applications']) >= 3 and doc['poses'] > 150
    assert doc['max_position_difference'] < EXACT, doc
    assert doc['max_heading_difference'] < EXACT, doc


def test_the_report_draws_every_robot(logs, tmp_path):
    res = _call('bd_ros.cli.report', logs[0], '--out', tmp_path, '--json', tmp_path / 'r.json')
    assert res.returncode == 0, res.stderr
    doc = json.loads((tmp_path / 'r.json').read_text())
    robots = doc['cell']['robots']
    assert [r['name'] for r in robots] == ['soft', 'stiff', 'rod']
    assert all(r['distance_m'] > 1e-6 for r in robots)
    assert (tmp_path / 'trajectory.png').stat().st_size > 10_000
    for name in ('soft', 'stiff', 'rod'):
        assert any(line.split()[:1] == [name] for line in res.stdout.splitlines()), res.stdout


def test_the_cell_log_is_republished(logs):
    """replay_node plays a cell's poses back: every message, every robot, in order."""
    from geometry_msgs.msg import PoseArray
    from rclpy.signals import SignalHandlerOptions
    expected = logio.LogReader(logs[0]).counts()['/poses']
    with rh.domain_id_lease() as domain:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('cell_replay_client', context=context)
        got = []
        node.create_subscription(PoseArray, '/poses', got.append, 1000)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            with rh.Proc(rh.python_module('bd_ros.nodes.replay_node', str(logs[0]), '--topics',
                                          '/poses', '--rate', '4', '--wait-for-subscribers',
                                          '20'),
                         env=rh.ros_env(domain)) as rp:
                deadline = time.monotonic() + 60
                while rp.popen.poll() is None and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                assert rp.wait(5) == 0, rp.describe()
        finally:
            executor.shutdown()
            node.destroy_node()
            context.try_shutdown()
    assert len(got) == expected
    assert all(len(m.poses) == 3 for m in got)
    stamps = [conv.stamp_from_msg(m.header.stamp) for m in got]
    assert stamps == sorted(stamps)
