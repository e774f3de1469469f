"""Tests of bd_ros.logio: schemas, writing, strict reading, CDR decoding, repair (no DDS)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from bd_ros import logio

rclpy_serialization = pytest.importorskip('rclpy.serialization')
serialize_message = rclpy_serialization.serialize_message


def to_plain(msg):
    """A rosidl message as nested dicts/lists, like :class:`logio.CdrDecoder` returns."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: to_plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ('array', 'ndarray'):
        items = [to_plain(v) for v in msg]
        return items
    if isinstance(msg, bytes):
        return msg
    return msg


def plain_equal(decoded, expected):
    if isinstance(expected, bytes) and isinstance(decoded, int):  # a scalar ``byte`` field
        return len(expected) == 1 and expected[0] == decoded
    if isinstance(decoded, bytes):
        return list(decoded) == [v if isinstance(v, int) else ord(v) for v in expected]
    if isinstance(expected, dict):
        return decoded.keys() == expected.keys() and all(plain_equal(decoded[k], expected[k])
                                                         for k in expected)
    if isinstance(expected, list):
        return len(decoded) == len(expected) and all(plain_equal(a, b)
                                                     for a, b in zip(decoded, expected))
    if isinstance(expected, float):
        return decoded == expected or (math.isnan(decoded) and math.isnan(expected))
    return decoded == expected


# --- schemas -----------------------------------------------------------------------------------

def test_definition_holds_every_dependency_once_in_rosbag2_form():
    text = logio.message_definition('nav_msgs/msg/Odometry')
    blocks = text.split('\n' + '=' * 80 + '\n')
    names = [b.splitlines()[0][5:] for b in blocks[1:]]
    assert all(b.startswith('MSG: ') for b in blocks[1:])
    assert set(names) == {'std_msgs/Header', 'builtin_interfaces/Time',
                          'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose',
                          'geometry_msgs/Point', 'geometry_msgs/Quaternion',
                          'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
                          'geometry_msgs/Vector3'}
    assert len(names) == len(set(names))
    assert 'child_frame_id' in blocks[0]


def test_definition_accepts_short_names_and_rejects_unknown_types():
    assert logio.message_definition('std_msgs/String') == \
        logio.message_definition('std_msgs/msg/String')
    with pytest.raises(LookupError, match='NoSuchType'):
        logio.message_definition('std_msgs/msg/NoSuchType')
    with pytest.raises(ValueError, match='type_name'):
        logio.message_definition('not a type')


def test_has_header():
    assert logio.has_header(logio.message_definition('geometry_msgs/msg/PoseStamped'))
    assert logio.has_header(logio.message_definition('diagnostic_msgs/msg/DiagnosticArray'))
    assert not logio.has_header(logio.message_definition('std_msgs/msg/Float64MultiArray'))
    assert not logio.has_header(logio.message_definition('visualization_msgs/msg/MarkerArray'))


def test_header_stamp_is_read_from_cdr_bytes():
    from geometry_msgs.msg import PoseStamped
    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = 1234, 567890
    assert logio.header_stamp_ns(serialize_message(m)) == 1234 * 10**9 + 567890
    assert logio.header_stamp_ns(b'\x00\x01\x00') is None


# --- CDR decoding ------------------------------------------------------------------------------

def _sample_messages():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path as PathMsg
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
    from visualization_msgs.msg import Marker, MarkerArray
    odom = Odometry()
    odom.header.frame_id = 'odom'
    odom.child_frame_id = 'base_link'
    odom.pose.covariance = [float(i) for i in range(36)]
    odom.twist.twist.angular.z = -0.5
    path = PathMsg()
    for i in range(3):
        p = PoseStamped()
        p.header.frame_id = 'f' * i
        p.pose.position.x = i * 1e-6
        path.poses.append(p)
    marker = Marker(ns='dumbbell', id=3, type=Marker.SPHERE, text='ünïcode')
    marker.points = [marker.pose.position] * 2
    marker.colors = [marker.color]
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name='a',
                                                    values=[KeyValue(key='k', value='v')])])
    arr = Float64MultiArray(data=[1.5, -2.0, 3e-9])
    arr.layout.dim = [MultiArrayDimension(label='x', size=3, stride=3)]
    return {'nav_msgs/msg/Odometry': odom, 'nav_msgs/msg/Path': path,
            'visualization_msgs/msg/MarkerArray': MarkerArray(markers=[marker, Marker()]),
            'diagnostic_msgs/msg/DiagnosticArray': diag,
            'std_msgs/msg/Float64MultiArray': arr, 'std_msgs/msg/String': String(data='{"a": 1}')}


@pytest.mark.parametrize('type_name', list(_sample_messages()))
def test_decoder_reads_what_rclpy_serialises(type_name):
    msg = _sample_messages()[type_name]
    dec = logio.CdrDecoder(type_name, logio.message_definition(type_name))
    assert plain_equal(dec.decode(serialize_message(msg)), to_plain(msg))


@settings(max_examples=60, deadline=None)
@given(x=st.floats(allow_nan=False), heading=st.floats(-10, 10),
       frame=st.text(max_size=12), data=st.lists(st.floats(allow_nan=False), max_size=8))
def test_decoder_round_trips_arbitrary_values(x, heading, frame, data):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64MultiArray
    frame = frame.replace('\x00', '')
    p = PoseStamped()
    p.header.frame_id = frame
    p.pose.position.x = x
    p.pose.orientation.z = math.sin(heading / 2)
    dec = logio.CdrDecoder('geometry_msgs/msg/PoseStamped',
                           logio.message_definition('geometry_msgs/msg/PoseStamped'))
    d = dec.decode(serialize_message(p))
    assert d['pose']['position']['x'] == x
    assert d['header']['frame_id'] == frame
    dec = logio.CdrDecoder('std_msgs/msg/Float64MultiArray',
                           logio.message_definition('std_msgs/msg/Float64MultiArray'))
    assert dec.decode(serialize_message(Float64MultiArray(data=data)))['data'] == data


def test_decoder_rejects_bytes_that_do_not_fit():
    from std_msgs.msg import String
    dec = logio.CdrDecoder('std_msgs/msg/String', logio.message_definition('std_msgs/msg/String'))
    good = serialize_message(String(data='hello'))
    for bad in (b'', good[:6], b'\x00\x01\x00\x00\xff\xff\xff\x7f', b'\x07\x07' + good[2:]):
        with pytest.raises(logio.LogError):
            dec.decode(bad)


# --- writing and reading -----------------------------------------------------------------------

def _write_log(path, bag=True, n=120, dt_ns=20_000_000, chunk_duration_s=0.5):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64MultiArray
    w = logio.LogWriter(path, bag=bag, chunk_duration_s=chunk_duration_s)
    reliable = logio.default_qos_profile()
    latched = logio.default_qos_profile(durability='transient_local', depth=1)
    cp = w.add_topic('/pose', 'geometry_msgs/msg/PoseStamped', qos_profiles=[reliable],
                     type_hash='RIHS01_' + '0' * 64)
    cf = w.add_topic('/forcing', 'std_msgs/msg/Float64MultiArray', qos_profiles=[latched])
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node',
                   {'radius1_m': 1.3e-6, 'model': 'averaged', 'robot_type': 'spring'})
    sent = {'/pose': [], '/forcing': []}
    for i in range(n):
        t = 10**9 + i * dt_ns
        p = PoseStamped()
        p.header.stamp.sec, p.header.stamp.nanosec = 50, i
        p.pose.position.x = i * 1e-7
        data = serialize_message(p)
        w.write(cp, data, t, logio.header_stamp_ns(data))
        sent['/pose'].append((t, data))
        if i % 3 == 0:
            data = serialize_message(Float64MultiArray(data=[1.0 * i, 2.0, 3e-6]))
            w.write(cf, data, t + 1000)
            sent['/forcing'].append((t + 1000, data))
    w.close()
    return w, sent


def test_round_trip_counts_values_times_and_metadata(tmp_path):
    w, sent = _write_log(tmp_path / 'run')
    r = logio.LogReader(tmp_path / 'run')
    assert r.bag_dir == tmp_path / 'run' and r.path == tmp_path / 'run' / 'run_0.mcap'
    assert r.profile == 'ros2'
    assert r.counts() == {'/pose': 120, '/forcing': 40}
    got = [(m.topic, m.log_time_ns, m.data) for m in r.messages()]
    want = sorted([(t, tm, d) for t, v in sent.items() for tm, d in v], key=lambda x: x[1])
    assert got == want
    pose = list(r.messages(['/pose']))
    assert [m.publish_time_ns for m in pose] == [50 * 10**9 + i for i in range(120)]
    assert [m.sequence for m in pose] == list(range(1, 121))
    assert r.metadata[logio.RUN_CONFIG_PREFIX + 'dynamics_node'] == \
        {'radius1_m': 1.3e-6, 'model': 'averaged', 'robot_type': 'spring'}
    assert r.topics['/forcing'].qos_profiles[0]['durability'] == 'transient_local'
    assert r.topics['/pose'].type_hash == 'RIHS01_' + '0' * 64
    assert r.duration_ns == 119 * 20_000_000 + 0
    decoded = [d['pose']['position']['x'] for _, d in r.decoded('/pose')]
    assert decoded == [i * 1e-7 for i in range(120)]


def test_chunks_span_at_most_the_chunk_duration(tmp_path):
    _write_log(tmp_path / 'run', n=200, chunk_duration_s=0.5)
    r = logio.LogReader(tmp_path / 'run')
    spans = [(c.end_ns - c.start_ns) / 1e9 for c in r.chunks]
    assert len(spans) >= 7 and max(spans) < 0.5
    assert {c.compression for c in r.chunks} == {'zstd'}


def test_an_idle_chunk_is_flushed_after_its_duration_of_wall_time(tmp_path):
    """A recorder that stops receiving still gets its last chunk to the disk (tick())."""
    import ros_helpers as rh
    w = logio.LogWriter(tmp_path / 'x.mcap', bag=False, chunk_duration_s=0.05)
    cid = w.add_topic('/a', 'std_msgs/msg/String')
    size0 = (tmp_path / 'x.mcap').stat().st_size
    w.write(cid, b'\x00\x01\x00\x00\x02\x00\x00\x00a\x00', 10**9)
    w.tick()  # too early: the chunk stays open
    assert (tmp_path / 'x.mcap').stat().st_size == size0

    def flushed():
        w.tick()
        return (tmp_path / 'x.mcap').stat().st_size > size0
    rh.wait_for(flushed, timeout=5, what='the chunk on disk')
    data = (tmp_path / 'x.mcap').read_bytes()
    (tmp_path / 'copy.mcap').write_bytes(data)  # as if killed now
    assert logio.repair(tmp_path / 'copy.mcap').messages == 1
    w.close()


def test_metadata_yaml_is_rosbag2_version_9(tmp_path):
    _write_log(tmp_path / 'run')
    doc = yaml.safe_load((tmp_path / 'run' / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == 160
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics['/pose']['message_count'] == 120
    assert topics['/pose']['topic_metadata']['serialization_format'] == 'cdr'
    assert topics['/forcing']['topic_metadata']['offered_qos_profiles'][0]['durability'] == \
        'transient_local'
    assert info['files'][0]['message_count'] == 160


def test_independent_readers_accept_bag_and_bare_mcap(tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    _, sent = _write_log(tmp_path / 'run')
    _write_log(tmp_path / 'bare.mcap', bag=False)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / 'run') as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/pose': 120,
                                                                     '/forcing': 40}
        xs = [store.deserialize_cdr(raw, c.msgtype).pose.position.x
              for c, _, raw in reader.messages() if c.topic == '/pose']
    assert xs == [i * 1e-7 for i in range(120)]
    with AnyReader([tmp_path / 'bare.mcap']) as reader:
        counts = {}
        for c, _, raw in reader.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
            reader.deserialize(raw, c.msgtype)
    assert counts == {'/pose': 120, '/forcing': 40}
    got = [(m.channel.topic, m.ros_msg) for m in read_ros2_messages(str(tmp_path / 'bare.mcap'))]
    assert len(got) == 160
    assert [m.data[0] for t, m in got if t == '/forcing'] == [3.0 * i for i in range(40)]


def test_unwritable_outputs_fail_in_the_constructor(tmp_path):
    afile = tmp_path / 'file'
    afile.write_text('x')
    existing = tmp_path / 'exists.mcap'
    existing.write_text('x')
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    for target, bag in ((afile / 'run', True), (tmp_path / 'missing' / 'run', True),
                        (tmp_path / 'full', True), (afile / 'x.mcap', False),
                        (existing, False), ('/proc/bd_ros_log_test', True)):
        with pytest.raises(logio.LogError) as err:
            logio.LogWriter(target, bag=bag)
        assert '\n' not in str(err.value) and str(target).split('/')[-1] in str(err.value)
    assert not list((tmp_path / 'full').glob('*.mcap'))
    with pytest.raises(ValueError, match='chunk_duration_s'):
        logio.LogWriter(tmp_path / 'ok', chunk_duration_s=0)


# --- bad input ---------------------------------------------------------------------------------

def test_bad_logs_give_one_line_errors(tmp_path):
    _write_log(tmp_path / 'good.mcap', bag=False)
    data = (tmp_path / 'good.mcap').read_bytes()
    (tmp_path / 'empty.mcap').write_bytes(b'')
    (tmp_path / 'text.mcap').write_text('hello world')
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    (tmp_path / 'flip.mcap').write_bytes(bytes(flipped))
    (tmp_path / 'nobag').mkdir()
    cases = {'missing.mcap': 'no such file', 'empty.mcap': 'empty', 'text.mcap': 'not an MCAP',
             'cut.mcap': 'truncated', 'flip.mcap': 'corrupted', 'nobag': 'no .mcap'}
    for name, words in cases.items():
        with pytest.raises(logio.LogError) as err:
            logio.LogReader(tmp_path / name)
        assert words in str(err.value) and '\n' not in str(err.value), name


# --- repair ------------------------------------------------------------------------------------

def test_repair_keeps_every_complete_chunk(tmp_path):
    _write_log(tmp_path / 'run', n=200, chunk_duration_s=0.5)
    full = logio.LogReader(tmp_path / 'run')
    chunk_ends = sorted(c.offset + c.length for c in full.chunks)
    mcap_file = tmp_path / 'run' / 'run_0.mcap'
    data = mcap_file.read_bytes()
    # Cut inside the fourth chunk, as a SIGKILL would: the first three survive.
    cut = (chunk_ends[2] + chunk_ends[3]) // 2
    kept = [m for m in full.messages() if m.log_time_ns <= full.chunks[2].end_ns]
    mcap_file.write_bytes(data[:cut])
    (tmp_path / 'run' / 'metadata.yaml').unlink()
    with pytest.raises(logio.LogError, match='repair'):
        logio.LogReader(tmp_path / 'run')
    result = logio.repair(tmp_path / 'run')
    assert not result.was_complete and result.messages == len(kept)
    assert result.backup.read_bytes() == data[:cut]
    r = logio.LogReader(tmp_path / 'run')
    assert [(m.topic, m.log_time_ns, m.data) for m in r.messages()] == \
        [(m.topic, m.log_time_ns, m.data) for m in kept]
    assert r.metadata[logio.RUN_CONFIG_PREFIX + 'dynamics_node']['model'] == 'averaged'
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / 'run') as reader:
        assert sum(c.msgcount for c in reader.connections) == len(kept)
    again = logio.repair(tmp_path / 'run')
    assert again.was_complete and again.messages == len(kept)


def test_repair_without_any_chunk_keeps_topics(tmp_path):
    w = logio.LogWriter(tmp_path / 'x.mcap', bag=False)
    w.add_topic('/pose', 'geometry_msgs/msg/PoseStamped')
    w.add_metadata('bd_ros.recorder', {'software_version': '1'})
    w._file.flush()
    data = (tmp_path / 'x.mcap').read_bytes()
    result = logio.repair(tmp_path / 'x.mcap', backup=False)
    assert result.messages == 0 and not (tmp_path / 'x.mcap.broken').exists()
    r = logio.LogReader(tmp_path / 'x.mcap')
    assert r.message_count == 0 and r.metadata['bd_ros.recorder'] == {'software_version': 1}
    assert len(data) > 8
    with pytest.raises(logio.LogError, match='nothing to repair|cannot repair'):
        (tmp_path / 'e.mcap').write_bytes(b'')
        logio.repair(tmp_path / 'e.mcap')


# --- misc --------------------------------------------------------------------------------------

def test_qos_and_metadata_text_round_trip():
    profiles = [logio.default_qos_profile(), logio.default_qos_profile('best_effort', depth=0)]
    assert logio.parse_qos_profiles(logio.qos_profiles_yaml(profiles)) == profiles
    assert logio.parse_qos_profiles('') == []
    with pytest.raises(logio.LogError):
        logio.parse_qos_profiles('{not: [a list')
    values = {'a': 1.5, 'b': 'text', 'c': [1, 2], 'd': True}
    assert logio.decode_metadata(logio.encode_metadata(values)) == values


def test_logio_does_not_import_rclpy():
    code = ('import sys; import bd_ros.logio, bd_ros.cli.report, bd_ros.cli.log; '
            'assert "rclpy" not in sys.modules, "rclpy imported"')
    subprocess.run([sys.executable, '-c', code], check=True, cwd=Path(__file__).parent.parent)
