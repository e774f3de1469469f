"""recorder_node as a real process on real DDS (loopback, own ROS_DOMAIN_ID per test).

The topics come from the fake system in ``ros_helpers`` (deterministic content), so every
recorded byte can be checked against what was published.
"""
from __future__ import annotations

import json
import signal
import sys
import time

import pytest
import yaml

import ros_helpers as rh
from bd_ros import logio

from rclpy.serialization import deserialize_message  # noqa: E402

RATE_HZ = 50.0
COUNT = 60


@pytest.fixture
def domain():
    with rh.domain_id_lease() as domain_id:
        yield domain_id


def recorder(domain_id, *params, env_extra=None):
    args = rh.python_module('bd_ros.nodes.recorder_node', '--ros-args')
    for p in params:
        args += ['-p', p]
    return rh.Proc(args, env=rh.ros_env(domain_id, **(env_extra or {})))


def fake_system(domain_id, *args):
    return rh.Proc(rh.helper_command('fake-system', *args), env=rh.ros_env(domain_id))


def is_fake_message(data: bytes, topic: str, i: int, count: int = COUNT) -> bool:
    """Whether CDR ``data`` holds the ``i``-th fake message of ``topic`` (compared as values:
    CDR padding bytes are not deterministic)."""
    expected = rh.fake_message(topic, i, RATE_HZ, count)
    return deserialize_message(bytes(data), type(expected)) == expected


def record_run(domain_id, output, *params, fake_args=()):
    return rh.record_fake_run(domain_id, output, *params, count=COUNT, rate_hz=RATE_HZ,
                              fake_args=fake_args)


def test_recorded_run_is_read_back_by_rosbags_and_mcap_ros2(domain, tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / 'run'
    log = record_run(domain, out)
    assert 'Traceback' not in log
    assert (out / 'metadata.yaml').is_file()
    topics = {'/' + t.lstrip('/'): t for t in rh.FAKE_TOPICS}

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == \
            {t: COUNT for t in topics}
        assert {c.topic: c.msgtype for c in reader.connections} == \
            {'/' + t.lstrip('/'): ty for t, ty in rh.FAKE_TOPICS.items()}
        seen = {t: 0 for t in topics}
        for conn, _, raw in reader.messages():
            i = seen[conn.topic]
            assert is_fake_message(raw, topics[conn.topic], i), (conn.topic, i)
            seen[conn.topic] += 1
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == '/pose':
                assert msg.pose.position.x == rh.fake_position(i / RATE_HZ)[0]
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos['/goal_pose'][0].durability.name == 'TRANSIENT_LOCAL'
        assert qos['/pose'][0].reliability.name == 'RELIABLE'

    mcap_file = next(out.glob('*.mcap'))
    per_topic: dict[str, list] = {t: [] for t in topics}
    for m in read_ros2_messages(str(mcap_file)):
        per_topic[m.channel.topic].append(m)
    assert {t: len(v) for t, v in per_topic.items()} == {t: COUNT for t in topics}
    for i, m in enumerate(per_topic['/forcing']):
        assert list(m.ros_msg.data) == list(rh.fake_message('forcing', i, RATE_HZ, COUNT).data)
    for i, m in enumerate(per_topic['/heading_controller_node/status']):
        assert json.loads(m.ros_msg.data)['i'] == i
    # Header stamp as publish time, log time from the recorder's clock.
    for i, m in enumerate(per_topic['/pose']):
        assert m.publish_time_ns == round((rh.FAKE_T0_S + i / RATE_HZ) * 1e9)
        assert abs(m.log_time_ns - time.time_ns()) < 120e9

    reader = logio.LogReader(out)
    meta = reader.metadata[logio.RECORDER_METADATA]
    assert meta['software'] == 'bd_ros' and meta['software_version'] == logio.software_version()
    assert meta['parameters']['output'] == str(out)
    # /clock was asked for but never published: the log says so, nothing fails.
    assert '/clock' in log and 'never seen' in log


def test_bare_mcap_with_sigterm_and_run_config_file(domain, tmp_path):
    from rosbags.highlevel import AnyReader
    params = tmp_path / 'robot.yaml'
    params.write_text(yaml.safe_dump({'dynamics_node': {'ros__parameters': {
        'radius1_m': 2.0e-6, 'model': 'full'}}}))
    out = tmp_path / 'bare.mcap'
    # A live node whose parameters the recorder asks for (query_nodes default).
    controller = ('import rclpy; rclpy.init(); n = rclpy.create_node("heading_controller_node");'
                  ' n.declare_parameter("heading_tolerance_rad", 0.02); '
                  'n.declare_parameter("speed_mode", "set"); rclpy.spin(n)')
    with rh.Proc([sys.executable, '-c', controller], env=rh.ros_env(domain)), \
            recorder(domain, f'output:={out}', 'output_format:=mcap',
                     f'run_config_file:={params}',
                     'topics:=[pose, forcing, heading_goal]') as rec:
        rh.wait_for_output(rec, 'recording to', timeout=15)
        with fake_system(domain, '--count', '30', '--topics', 'pose', 'forcing',
                         'heading_goal') as fake:
            assert fake.wait(timeout=40) == 0, fake.describe()
        rh.wait_for_output(rec, 'stored the parameters of /heading_controller_node')
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=15) == 0, rec.describe()
    assert not (tmp_path / 'metadata.yaml').exists()
    with AnyReader([out]) as reader:
        counts: dict[str, int] = {}
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            reader.deserialize(raw, conn.msgtype)
    assert counts == {'/pose': 30, '/forcing': 30, '/heading_goal': 30}
    queried = logio.LogReader(out).metadata[logio.RUN_CONFIG_PREFIX + 'heading_controller_node']
    assert queried['heading_tolerance_rad'] == 0.02 and queried['speed_mode'] == 'set'
    assert queried['source'] == 'query:/heading_controller_node'
    config = logio.LogReader(out).metadata[logio.RUN_CONFIG_PREFIX + 'dynamics_node']
    assert config['radius1_m'] == 2.0e-6 and config['model'] == 'full'
    from bd_ros import config as bd_config
    # The schema's default fills what the file omits.
    assert config['radius2_m'] == bd_config.defaults(bd_config.DYNAMICS_PARAMS)['radius2_m']


def test_unwritable_output_fails_at_start(domain, tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    cases = [([f'output:={blocker / "run"}'], 'recorder_node: error: cannot'),
             ([f'output:={tmp_path / "no" / "such" / "dir"}'], 'recorder_node: error: cannot'),
             (['output_format:=zip', f'output:={tmp_path / "x"}'], 'output_format')]
    procs = [recorder(domain, *params) for params, _ in cases]  # started side by side
    for proc, (_, words) in zip(procs, cases):
        with proc:
            assert proc.wait(timeout=20) == 2, proc.describe()
            err = proc.stderr.strip()
            assert words in err and '\n' not in err and 'Traceback' not in err, err
    assert list(tmp_path.iterdir()) == [blocker]


def test_a_topic_with_two_types_is_reported_not_fatal(domain, tmp_path):
    """/heading_goal published as String and as Float64: warned about, the rest recorded."""
    out = tmp_path / 'run'
    clash = ('import rclpy, sys, time; import std_msgs.msg as m; rclpy.init(); '
             'n = rclpy.create_node("clash_" + sys.argv[1]); '
             'p = n.create_publisher(getattr(m, sys.argv[1]), "heading_goal", 10); '
             'print("up", file=sys.stderr, flush=True); time.sleep(60)')
    with rh.Proc([sys.executable, '-c', clash, 'String'], env=rh.ros_env(domain)) as c1, \
            rh.Proc([sys.executable, '-c', clash, 'Float64'], env=rh.ros_env(domain)) as c2, \
            recorder(domain, f'output:={out}', 'topics:=[pose, heading_goal]') as rec:
        rh.wait_for_output(c1, 'up')
        rh.wait_for_output(c2, 'up')
        rh.wait_for_output(rec, 'recording to', timeout=15)
        with fake_system(domain, '--count', '20', '--topics', 'pose') as fake:
            assert fake.wait(timeout=40) == 0, fake.describe()
        # The warning needs both publishers discovered (the recorder rescans the graph every
        # rescan_period_s); on a loaded machine that can take longer than the poses.
        try:
            rh.wait_for(lambda: 'not recording /heading_goal' in rec.stderr, timeout=30,
                        what='the warning about /heading_goal')
        except AssertionError as exc:
            raise AssertionError(f'{exc}\nrecorder:\n{rec.describe()}') from None
        rec.send_signal(signal.SIGINT)
        assert rec.wait(timeout=15) == 0, rec.describe()
    assert 'type' in rec_warning(rec) and 'Traceback' not in rec.stderr
    counts = logio.LogReader(out).counts()
    assert counts['/pose'] == 20 and counts.get('/heading_goal', 0) == 0


def rec_warning(rec) -> str:
    return next(line for line in rec.stderr.splitlines() if 'not recording' in line)


def test_sigkill_then_repair_keeps_everything_before_the_last_chunk(domain, tmp_path):
    out = tmp_path / 'run'
    with recorder(domain, f'output:={out}', 'topics:=[pose, forcing, odom]',
                  'chunk_duration_s:=0.5') as rec:
        rh.wait_for_output(rec, 'recording to', timeout=15)
        with fake_system(domain, '--forever', '--topics', 'pose', 'forcing', 'odom') as fake:
            rh.wait_for_output(fake, 'published 100', timeout=30)  # 2 s of data
            killed_ns = time.time_ns()
            rec.popen.send_signal(signal.SIGKILL)
            rec.wait(timeout=10)
    assert not (out / 'metadata.yaml').exists()
    with pytest.raises(logio.LogError, match='truncated'):
        logio.LogReader(out)
    result = logio.repair(out)
    assert not result.was_complete
    reader = logio.LogReader(out)
    counts = reader.counts()
    assert set(counts) == {'/pose', '/forcing', '/odom'}
    # What survives is everything up to the last chunk: at most 0.5 s (+ scheduling) lost.
    assert (killed_ns - reader.end_ns) / 1e9 < 0.5 + 0.3
    for topic in counts:
        msgs = list(reader.messages([topic]))
        assert [m.sequence for m in msgs] == list(range(1, len(msgs) + 1))  # no gap
        for m in msgs[:: max(1, len(msgs) // 10)]:
            assert is_fake_message(m.data, topic.lstrip('/'), m.sequence - 1, count=50)
    with open(out / 'metadata.yaml') as f:
        info = yaml.safe_load(f)['rosbag2_bagfile_information']
    assert info['message_count'] == sum(counts.values())


def test_help_prints_parameters_and_records_nothing(tmp_path):
    import subprocess
    res = subprocess.run(rh.python_module('bd_ros.nodes.recorder_node', '--help'),
                         capture_output=True, text=True, timeout=60, cwd=tmp_path,
                         env=rh.ros_env(0))
    assert res.returncode == 0 and 'chunk_duration_s' in res.stdout and 'bd-log repair' in \
        res.stdout
    assert list(tmp_path.iterdir()) == []
