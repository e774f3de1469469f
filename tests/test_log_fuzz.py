"""Fuzz: a few hundred damaged logs through the reader, replay's loading, the report and repair.

Every one must either work or fail with a one-line :class:`~bd_ros.logio.LogError` (exit status 2
for the commands), never another exception, a traceback or a hang (each case is bounded by an
alarm). A handful also go through the real commands as processes.
"""
from __future__ import annotations

import contextlib
import io
import json
import random
import shutil
import signal
import struct
import subprocess
import time

import pytest

import cdr_messages as cdr
import ros_helpers as rh
from bd_ros import logio
from bd_ros.cli import log as log_cli
from bd_ros.cli import report
from bd_ros.nodes import replay_node

SEED = 20130717
CASE_TIMEOUT_S = 5


@pytest.fixture(scope='module')
def base(tmp_path_factory):
    """A small valid bag: five chunks, metadata, every topic the report decodes."""
    path = tmp_path_factory.mktemp('fuzz') / 'base'
    w = logio.LogWriter(path, chunk_duration_s=0.2)
    ch = {t: cdr.add_topic(w, t, ty, qos_profiles=[logio.default_qos_profile()]) for t, ty in (
        ('/pose', 'geometry_msgs/msg/PoseStamped'), ('/heading_goal', 'std_msgs/msg/Float64'),
        ('/forcing', 'std_msgs/msg/Float64MultiArray'),
        ('/heading_controller_node/status', 'std_msgs/msg/String'))}
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'radius1_m': 1e-6})
    for i in range(50):
        t = 10**9 + i * 20_000_000
        w.write(ch['/pose'], cdr.serialize('geometry_msgs/msg/PoseStamped', {'pose': {
            'position': {'x': i * 1e-7}, 'orientation': {'w': 1.0}}}), t)
        if i % 5 == 0:
            w.write(ch['/heading_goal'], cdr.serialize('std_msgs/msg/Float64',
                                                       {'data': 0.1 * i}), t)
            w.write(ch['/forcing'], cdr.serialize('std_msgs/msg/Float64MultiArray',
                                                  {'data': [1.0, 2.0, 3e-6]}), t)
            w.write(ch['/heading_controller_node/status'], cdr.serialize(
                'std_msgs/msg/String', {'data': json.dumps({'phi0': 0.1 * i})}), t)
    w.close()
    return path


@pytest.fixture(scope='module')
def base_without_crcs(base, tmp_path_factory):
    """The same log written without CRCs (as other writers may): damage then reaches the
    record parser, the CDR decoder and the report instead of stopping at a checksum."""
    from mcap.writer import Writer
    src = logio.LogReader(base)
    path = tmp_path_factory.mktemp('fuzz') / 'nocrc.mcap'
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=2048, enable_crcs=False, enable_data_crcs=False)
        w.start(profile='ros2', library='test')
        ids = {}
        for cid, t in src.channels.items():
            sid = w.register_schema(t.type_name, 'ros2msg', t.definition.encode())
            ids[cid] = w.register_channel(t.name, 'cdr', sid, dict(t.metadata))
        for m in src.messages():
            w.add_message(ids[m.channel_id], m.log_time_ns, m.data, m.publish_time_ns)
        w.finish()
    logio.LogReader(path)
    return path


def _mutants(data: bytes, rng: random.Random, scale: float = 1.0):
    """``(kind, bytes)`` of damaged copies of ``data``."""
    n = len(data)
    for _ in range(int(60 * scale)):
        yield 'truncate', data[:rng.randrange(0, n)]
    for _ in range(int(80 * scale)):
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(n)] ^= 1 << rng.randrange(8)
        yield 'flip', bytes(b)
    for _ in range(int(60 * scale)):
        b = bytearray(data)
        pos = rng.randrange(8, n - 8)
        value = rng.choice([0, 1, 2**63 - 1, 2**64 - 1, 2**32, rng.randrange(2**64),
                            rng.randrange(n)])
        b[pos:pos + 8] = struct.pack('<Q', value)
        yield 'u64', bytes(b)
    for _ in range(int(40 * scale)):
        pos = rng.randrange(n)
        if rng.random() < 0.5:
            yield 'insert', data[:pos] + bytes(rng.randrange(256) for _ in range(
                rng.randint(1, 16))) + data[pos:]
        else:
            yield 'delete', data[:pos] + data[pos + rng.randint(1, 64):]
    for _ in range(int(30 * scale)):
        a = rng.randrange(n)
        b = min(n, a + rng.randint(1, 512))
        yield 'zero', data[:a] + bytes(b - a) + data[b:]


def _garbage_payload_logs(tmp_path, rng: random.Random, count: int):
    """Valid containers (CRCs right) holding messages whose bytes do not fit their schema."""
    good = {'/pose': cdr.serialize('geometry_msgs/msg/PoseStamped',
                                   {'pose': {'orientation': {'w': 1.0}}}),
            '/forcing': cdr.serialize('std_msgs/msg/Float64MultiArray', {'data': [1.0, 2.0]}),
            '/heading_controller_node/status': cdr.serialize('std_msgs/msg/String',
                                                             {'data': '{"phi0": 1}'})}
    types = {'/pose': 'geometry_msgs/msg/PoseStamped',
             '/forcing': 'std_msgs/msg/Float64MultiArray',
             '/heading_controller_node/status': 'std_msgs/msg/String'}
    for k in range(count):
        path = tmp_path / f'garbage{k}.mcap'
        w = logio.LogWriter(path, bag=False)
        topic = rng.choice(sorted(types))
        cid = cdr.add_topic(w, topic, types[topic])
        for i in range(5):
            b = bytearray(good[topic])
            if i == 4:
                for _ in range(rng.randint(1, 6)):
                    b[rng.randrange(len(b))] = rng.randrange(256)
                if rng.random() < 0.3:
                    b = b[:rng.randrange(len(b))]
            w.write(cid, bytes(b), 10**9 + i * 10**7)
        w.close()
        yield 'payload', path


@contextlib.contextmanager
def alarm(seconds: float, what: str):
    """Raise ``TimeoutError`` naming the case if the block takes more than ``seconds``.

    The per-test timeout (pytest-timeout's signal method) runs on the same real-time interval
    timer: its handler and what is left of its time are put back afterwards, less the time the
    block took, so the test keeps its own bound. When less than ``seconds`` is left of it, the
    test's timeout fires first, unchanged."""
    outer_handler = signal.getsignal(signal.SIGALRM)
    outer_left, _ = signal.getitimer(signal.ITIMER_REAL)
    if outer_left and outer_left <= seconds:
        yield
        return

    def on_alarm(*_):
        raise TimeoutError(f'{what} took more than {seconds} s')
    start = time.monotonic()
    signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, outer_handler)
        if outer_left:
            signal.setitimer(signal.ITIMER_REAL,
                             max(outer_left - (time.monotonic() - start), 1e-3))


def _check_one(path, kind):
    """Reader, replay loading and report on ``path``: ok or one-line LogError / exit 2."""
    outcome = {}
    try:
        r = logio.LogReader(path)
        sum(1 for _ in r.messages())
        outcome['reader'] = 'ok'
    except logio.LogError as exc:
        assert '\n' not in str(exc) and str(exc), (kind, str(exc))
        outcome['reader'] = 'error'
    try:
        replay_node.load(replay_node.parse_args([str(path)]))
        outcome['replay'] = 'ok'
    except logio.LogError as exc:
        assert '\n' not in str(exc), (kind, str(exc))
        outcome['replay'] = 'error'
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = report.main([str(path), '--no-plots'])
    assert rc in (0, 2), (kind, rc)
    if rc == 2:
        line = err.getvalue().strip()
        assert line.startswith('bd-report: error:') and '\n' not in line, (kind, line)
    outcome['report'] = rc
    return outcome


def test_hundreds_of_damaged_logs(base, base_without_crcs, tmp_path):
    rng = random.Random(SEED)
    target = tmp_path / 'case.mcap'
    tally: dict[tuple, int] = {}
    cases = 0
    sources = [('crc', next(base.glob('*.mcap')).read_bytes(), 0.6),
               ('nocrc', base_without_crcs.read_bytes(), 0.8)]
    for source, data, scale in sources:
        for kind, mutated in _mutants(data, rng, scale):
            target.write_bytes(mutated)
            with alarm(CASE_TIMEOUT_S, f'{source} {kind} case {cases}'):
                outcome = _check_one(target, kind)
            key = (source, kind, outcome['reader'], outcome['report'])
            tally[key] = tally.get(key, 0) + 1
            cases += 1
    for kind, path in _garbage_payload_logs(tmp_path, rng, 25):
        with alarm(CASE_TIMEOUT_S, f'{kind} case {cases}'):
            outcome = _check_one(path, kind)
        key = ('payload', kind, outcome['reader'], outcome['report'])
        tally[key] = tally.get(key, 0) + 1
        cases += 1
    assert cases >= 300
    # The damage was noticed where it can be: every truncation is an error, and so is every
    # flip in a file with CRCs; without CRCs some damage reads and reports as other values.
    assert not any(k[1] == 'truncate' and k[2] == 'ok' for k in tally), tally
    assert not any(k[:3] == ('crc', 'flip', 'ok') for k in tally), tally
    assert any(k[0] == 'nocrc' and k[2] == 'ok' for k in tally), tally  # decoder reached
    assert tally.get(('payload', 'payload', 'ok', 2), 0) > 0, tally


def test_bag_directory_damage(base, tmp_path):
    cases = {
        'garbage metadata.yaml': lambda d: (d / 'metadata.yaml').write_text(': : [\n'),
        'metadata names a missing file': lambda d: (d / 'metadata.yaml').write_text(
            'rosbag2_bagfile_information: {relative_file_paths: [nope.mcap]}'),
        'no mcap': lambda d: next(d.glob('*.mcap')).unlink(),
        'two mcaps, no metadata': lambda d: (
            (d / 'metadata.yaml').unlink(),
            shutil.copy(next(d.glob('*.mcap')), d / 'second.mcap')),
    }
    for name, damage in cases.items():
        d = tmp_path / name.replace(' ', '_').replace(',', '')
        shutil.copytree(base, d)
        damage(d)
        outcome = _check_one(d, name)
        if name != 'garbage metadata.yaml':  # falls back to the one .mcap beside it
            assert outcome['reader'] == 'error', name


def test_repair_of_damaged_logs(base, tmp_path):
    """Repair either rebuilds a readable log or says in one line why it cannot."""
    rng = random.Random(SEED + 1)
    data = next(base.glob('*.mcap')).read_bytes()
    for k, (kind, mutated) in enumerate(_mutants(data, rng)):
        if k % 5:
            continue
        target = tmp_path / f'r{k}.mcap'
        target.write_bytes(mutated)
        with alarm(CASE_TIMEOUT_S, f'repair {kind} {k}'):
            try:
                logio.repair(target, backup=False)
            except logio.LogError as exc:
                assert '\n' not in str(exc)
                continue
            logio.LogReader(target)  # a repaired log reads


def test_real_commands_on_damaged_logs(base, tmp_path):
    rng = random.Random(SEED + 2)
    data = next(base.glob('*.mcap')).read_bytes()
    files = []
    for k, (kind, mutated) in enumerate(_mutants(data, rng)):
        if k % 130 == 7:
            files.append(tmp_path / f'{kind}{k}.mcap')
            files[-1].write_bytes(mutated)
    files.append(tmp_path / 'garbage.mcap')
    files[-1].write_bytes(bytes(rng.randrange(256) for _ in range(3000)))
    files.append(next(base.glob('*.mcap')))  # and one good log: exit 0 all the way
    with rh.domain_id_lease() as domain:
        env = rh.ros_env(domain)
        commands = []
        for f in files:
            commands += [rh.python_module('bd_ros.cli.report', str(f), '--no-plots'),
                         rh.python_module('bd_ros.cli.log', 'info', str(f)),
                         rh.python_module('bd_ros.nodes.replay_node', str(f), '--rate', '50',
                                          '--quiet')]
        procs = [subprocess.Popen(c, env=env, cwd=rh.REPO_ROOT, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True) for c in commands]
        for cmd, proc in zip(commands, procs):
            try:
                _, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                raise AssertionError(f'{cmd[2:]} hung')
            assert proc.returncode in (0, 2), (cmd[2:], proc.returncode, err)
            assert 'Traceback' not in err, (cmd[2:], err)
            if proc.returncode == 2:
                assert len(err.strip().splitlines()) == 1, (cmd[2:], err)


def test_log_cli_info_and_repair(base, tmp_path, capsys):
    assert log_cli.main(['info', str(base)]) == 0
    out = capsys.readouterr().out
    assert '/pose' in out and 'bd_ros.run_config.dynamics_node' in out
    d = tmp_path / 'cut'
    shutil.copytree(base, d)
    f = next(d.glob('*.mcap'))
    f.write_bytes(f.read_bytes()[:-500])
    assert log_cli.main(['info', str(d)]) == 2
    assert 'bd-log repair' in capsys.readouterr().err
    assert log_cli.main(['repair', str(d)]) == 0
    assert 'repaired' in capsys.readouterr().out
    assert log_cli.main(['info', str(d)]) == 0
