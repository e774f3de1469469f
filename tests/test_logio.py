"""Tests of bd_ros.logio: schemas, writing, strict reading, CDR decoding, repair (no DDS)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

import cdr_messages as cdr
from bd_ros import logio
from bd_ros.logio.decoding import message_decoder


def _store():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def rosbags_plain(msg):
    """A ``rosbags`` message as nested dicts/lists, the form :meth:`LogReader.decoded` gives."""
    import dataclasses
    if dataclasses.is_dataclass(msg):
        return {f.name: rosbags_plain(getattr(msg, f.name)) for f in dataclasses.fields(msg)
                if f.name != '__msgtype__' and not f.name.isupper()}   # type and constants
    if isinstance(msg, np.ndarray):
        return msg.tobytes() if msg.dtype == np.uint8 else msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [rosbags_plain(v) for v in msg]
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def plain_equal(decoded, expected):
    if isinstance(decoded, bytes) or isinstance(expected, bytes):
        return bytes(decoded) == bytes(expected)
    if isinstance(expected, dict):
        return decoded.keys() == expected.keys() and all(plain_equal(decoded[k], expected[k])
                                                         for k in expected)
    if isinstance(expected, list):
        return len(decoded) == len(expected) and all(plain_equal(a, b)
                                                     for a, b in zip(decoded, expected))
    if isinstance(expected, float):
        return decoded == expected or (math.isnan(decoded) and math.isnan(expected))
    return decoded == expected


def decoder(type_name):
    return message_decoder(type_name, 'ros2msg', cdr.definition(type_name).encode(), 'cdr')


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
    data = cdr.serialize('geometry_msgs/msg/PoseStamped',
                         {'header': {'stamp': {'sec': 1234, 'nanosec': 567890}}})
    assert logio.header_stamp_ns(data) == 1234 * 10**9 + 567890
    assert logio.header_stamp_ns(b'\x00\x01\x00') is None


# --- CDR decoding ------------------------------------------------------------------------------

def _sample_messages():
    """Messages as dicts, each type's awkward parts: nested arrays, strings, covariances."""
    pose = {'position': {'x': 1e-6, 'y': -2.5}, 'orientation': {'z': 0.6, 'w': 0.8}}
    return {
        'nav_msgs/msg/Odometry': {'header': {'frame_id': 'odom', 'stamp': {'sec': 3}},
                                  'child_frame_id': 'base_link',
                                  'pose': {'pose': pose, 'covariance': [float(i)
                                                                        for i in range(36)]},
                                  'twist': {'twist': {'angular': {'z': -0.5}}}},
        'nav_msgs/msg/Path': {'poses': [{'header': {'frame_id': 'f' * i},
                                         'pose': {'position': {'x': i * 1e-6}}}
                                        for i in range(3)]},
        'visualization_msgs/msg/MarkerArray': {'markers': [
            {'ns': 'dumbbell', 'id': 3, 'type': 2, 'text': 'ünïcode',
             'points': [{'x': 1.0}, {'y': 2.0}], 'colors': [{'r': 0.5, 'a': 1.0}]}, {}]},
        'diagnostic_msgs/msg/DiagnosticArray': {'status': [
            {'level': 1, 'name': 'a', 'values': [{'key': 'k', 'value': 'v'}]}]},
        'std_msgs/msg/Float64MultiArray': {'layout': {'dim': [{'label': 'x', 'size': 3,
                                                               'stride': 3}]},
                                           'data': [1.5, -2.0, 3e-9]},
        'std_msgs/msg/String': {'data': '{"a": 1}'},
    }


def _rosbags_bytes(type_name, values):
    """The bytes ``rosbags`` serializes for ``values``, and its message object."""
    store = _store()
    msg = store.deserialize_cdr(cdr.serialize(type_name, values), type_name)
    return bytes(store.serialize_cdr(msg, type_name)), msg


@pytest.mark.parametrize('type_name', list(_sample_messages()))
def test_decoder_reads_what_rosbags_serialises(type_name):
    data, msg = _rosbags_bytes(type_name, _sample_messages()[type_name])
    assert plain_equal(decoder(type_name)(data), rosbags_plain(msg))


@settings(max_examples=60, deadline=None)
@given(x=st.floats(allow_nan=False), heading=st.floats(-10, 10),
       frame=st.text(max_size=12), data=st.lists(st.floats(allow_nan=False), max_size=8))
def test_decoder_round_trips_arbitrary_values(x, heading, frame, data):
    frame = frame.replace('\x00', '')
    raw, _ = _rosbags_bytes('geometry_msgs/msg/PoseStamped', {
        'header': {'frame_id': frame},
        'pose': {'position': {'x': x}, 'orientation': {'z': math.sin(heading / 2)}}})
    d = decoder('geometry_msgs/msg/PoseStamped')(raw)
    assert d['pose']['position']['x'] == x
    assert d['pose']['orientation']['z'] == math.sin(heading / 2)
    assert d['header']['frame_id'] == frame
    raw, _ = _rosbags_bytes('std_msgs/msg/Float64MultiArray', {'data': data})
    assert decoder('std_msgs/msg/Float64MultiArray')(raw)['data'] == data


def test_decoder_rejects_bytes_that_do_not_fit():
    dec = decoder('std_msgs/msg/String')
    good = cdr.serialize('std_msgs/msg/String', {'data': 'hello'})
    for bad in (b'', good[:6], b'\x00\x01\x00\x00\xff\xff\xff\x7f', b'\x07\x07' + good[2:],
                good[:4] + b'\x04\x00\x00\x00\xff\xfe\xfd\x00'):
        with pytest.raises(logio.LogError):
            dec(bad)


# --- writing and reading -----------------------------------------------------------------------

def _write_log(path, bag=True, n=120, dt_ns=20_000_000, chunk_duration_s=0.5):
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
        data = cdr.serialize('geometry_msgs/msg/PoseStamped', {
            'header': {'stamp': {'sec': 50, 'nanosec': i}},
            'pose': {'position': {'x': i * 1e-7}, 'orientation': {'w': 1.0}}})
        w.write(cp, data, t, logio.header_stamp_ns(data))
        sent['/pose'].append((t, data))
        if i % 3 == 0:
            data = cdr.serialize('std_msgs/msg/Float64MultiArray', {'data': [1.0 * i, 2.0, 3e-6]})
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


# --- logs from other writers -------------------------------------------------------------------

POSE = 'geometry_msgs/msg/PoseStamped'


def _pose_bytes(i):
    return cdr.serialize(POSE, {'pose': {'position': {'x': i * 1e-6}, 'orientation': {'w': 1.0}}})


def _check_poses(path, times):
    """The log at ``path`` holds /pose messages with x = i * 1e-6 at log times ``times[i]``."""
    r = logio.LogReader(path)
    assert r.counts() == {'/pose': len(times)} and r.topics['/pose'].type_name == POSE
    order = sorted(range(len(times)), key=lambda i: times[i])
    got = [(m.log_time_ns, d['pose']['position']['x']) for m, d in r.decoded('/pose')]
    assert got == [(times[i], i * 1e-6) for i in order]
    assert (r.start_ns, r.end_ns) == (min(times), max(times))
    middle = sorted(times)[len(times) // 2]
    assert [m.log_time_ns for m in r.messages(start_ns=middle)] == \
        [t for t in sorted(times) if t >= middle]


@pytest.mark.parametrize('chunked, compression, indexed', [
    (True, 'ZSTD', True), (True, 'LZ4', True), (True, 'NONE', True), (False, 'NONE', True),
    (True, 'ZSTD', False), (False, 'NONE', False)])
def test_mcap_library_files_of_every_layout_read(tmp_path, chunked, compression, indexed):
    """Chunked or not, any compression, with or without summary statistics and indexes (then
    read in one streaming pass); messages out of log-time order come out sorted."""
    from mcap.writer import CompressionType, IndexType, Writer
    path = tmp_path / 'x.mcap'
    times = [10**9 + ((7 * i) % 40) * 10**6 for i in range(40)]      # a permutation
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=600, compression=CompressionType[compression],
                   use_chunking=chunked, use_statistics=indexed,
                   index_types=IndexType.ALL if indexed else IndexType.NONE)
        w.start(profile='ros2', library='test')
        sid = w.register_schema(POSE, 'ros2msg', cdr.definition(POSE).encode())
        cid = w.register_channel('/pose', 'cdr', sid)
        for i, t in enumerate(times):
            w.add_message(cid, t, _pose_bytes(i), t)
        w.finish()
    _check_poses(path, times)


def test_mcap_ros2_writer_files_read(tmp_path):
    from mcap_ros2.writer import Writer
    path = tmp_path / 'x.mcap'
    times = [10**9 + i * 10**7 for i in range(30)]
    with open(path, 'wb') as f:
        w = Writer(f)
        schema = w.register_msgdef(POSE, cdr.definition(POSE))
        for i, t in enumerate(times):
            w.write_message('/pose', schema, {'pose': {'position': {'x': i * 1e-6},
                                                       'orientation': {'w': 1.0}}}, t)
        w.finish()
    _check_poses(path, times)


def test_rosbags_writer_bags_read(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = _store()
    times = [10**9 + i * 10**7 for i in range(30)]
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/pose', POSE, typestore=store)
        for i, t in enumerate(times):
            w.write(conn, t, store.serialize_cdr(store.deserialize_cdr(_pose_bytes(i), POSE),
                                                 POSE))
    _check_poses(tmp_path / 'bag', times)
