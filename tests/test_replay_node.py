"""replay_node as a real process into a live subscriber (loopback DDS, own ROS_DOMAIN_ID).

The replay's timing is judged on when it published each message: the DDS source timestamp,
which the subscriber receives with the message. The receive times add the delivery, which the
replay does not control and a loaded machine does not bound: the first messages of a stream
can wait tens of ms for the reader's side of the match (measured: 83 ms), and a subscriber
process that the scheduler leaves waiting at the end gets the last ones late, so a span of
receive times is off by either, whatever the replay does. The subscriber still gets every
message, in order, with the recorded bytes.
"""
from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest

import ros_helpers as rh
from bd_ros import logio

from rclpy import serialization  # noqa: E402

POSE_PERIOD_NS = 20_000_000
DURATION_S = 3.0
TYPES = {'/pose': 'geometry_msgs/msg/PoseStamped', '/forcing': 'std_msgs/msg/Float64MultiArray',
         '/goal_pose': 'geometry_msgs/msg/PoseStamped'}


@pytest.fixture
def domain():
    with rh.domain_id_lease() as domain_id:
        yield domain_id


@pytest.fixture(scope='module')
def log(tmp_path_factory):
    """A log with irregular intervals: poses every 20 ms +- a deterministic jitter (0..9 ms),
    forcing every 250 ms, two latched goal poses."""
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64MultiArray
    path = tmp_path_factory.mktemp('replay') / 'run'
    w = logio.LogWriter(path)
    latched = logio.default_qos_profile(durability='transient_local', depth=1)
    ch = {'/pose': w.add_topic('/pose', TYPES['/pose'],
                               qos_profiles=[logio.default_qos_profile()]),
          '/forcing': w.add_topic('/forcing', TYPES['/forcing'],
                                  qos_profiles=[logio.default_qos_profile()]),
          '/goal_pose': w.add_topic('/goal_pose', TYPES['/goal_pose'], qos_profiles=[latched])}
    t0 = 1_700_000_000 * 10**9
    n_pose = int(DURATION_S * 1e9 / POSE_PERIOD_NS)
    rows = []
    for i in range(n_pose):
        p = PoseStamped()
        p.pose.position.x = i * 1e-7
        rows.append((t0 + i * POSE_PERIOD_NS + (i * 7919 % 10) * 1_000_000, '/pose', p))
    for i in range(int(DURATION_S / 0.25)):
        rows.append((t0 + i * 250_000_000 + 5_000_000, '/forcing',
                     Float64MultiArray(data=[float(i), -float(i), 1e-6])))
    for i in range(2):
        g = PoseStamped()
        g.pose.position.y = 1e-5 * (i + 1)
        rows.append((t0 + int(i * 1.5e9) + 1_000_000, '/goal_pose', g))
    for t, topic, msg in sorted(rows, key=lambda r: r[0]):
        w.write(ch[topic], serialization.serialize_message(msg), t)
    w.close()
    return path


def receiver(domain_id, out, count, topics=TYPES, timeout=30, source_stamps=False):
    specs = [f'{t}={ty}' for t, ty in topics.items()]
    extra = ['--source-stamps'] if source_stamps else []
    return rh.start_receiver(specs, out, rh.ros_env(domain_id), count=count, timeout=timeout,
                             extra=extra)


def replay(domain_id, *args):
    return rh.Proc(rh.python_module('bd_ros.nodes.replay_node', *map(str, args)),
                   env=rh.ros_env(domain_id))


def run_replay(domain_id, tmp_path, log, *args, topics=TYPES, count=None):
    reader = logio.LogReader(log)
    if count is None:
        count = sum(reader.counts()[t] for t in topics if t in reader.topics)
    out = tmp_path / 'received.json'
    with receiver(domain_id, out, count, topics, source_stamps=True) as rx:
        with replay(domain_id, log, '--wait-for-subscribers', 15, *args) as rp:
            assert rp.wait(timeout=60) == 0, rp.describe()
            progress = rp.stderr
        assert rx.wait(timeout=30) == 0, rx.describe()
    return json.loads(out.read_text()), progress, reader


class SchedulerJitter:
    """How late this machine wakes a thread from a 20 ms sleep, measured during a test.

    The replay's timing can be no better than the machine's scheduling: on a loaded machine
    (other jobs, a hypervisor taking the CPU away) wake-ups come late by milliseconds whatever
    the program does. An interval error is the difference of two wake-ups' lateness, so the
    timing assertions allow the spec's 2 ms plus twice that p99 lateness (~0.2 ms on an idle
    machine).
    """

    def __enter__(self):
        self.lateness: list[float] = []
        self._stop = threading.Event()

        def run():
            while not self._stop.is_set():
                target = time.monotonic() + 0.02
                time.sleep(0.02)
                self.lateness.append(time.monotonic() - target)
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    @property
    def p99_ns(self) -> float:
        return float(np.percentile(self.lateness, 99)) * 1e9 if self.lateness else 0.0


def interval_errors(recv_ns, log_ns, rate):
    return np.abs(np.diff(np.asarray(recv_ns, float)) - np.diff(np.asarray(log_ns, float)) / rate)


#: Intervals beyond the p99 that may miss the bound: one stall of the whole machine (~22 ms,
#: seen here in every process at once, and once in a CI run) spoils the ~5 intervals of a
#: 200 Hz stream that it spans; a replay that is late by itself spoils far more.
STALL_INTERVALS = 6


def assert_intervals_kept(jitter: SchedulerJitter, recv_ns, log_ns, rate):
    """The replay keeps the recorded intervals (scaled by ``rate``) to 2 ms at p99, plus the
    machine's own wake-up lateness, allowing one stall of the machine."""
    errors = np.sort(interval_errors(recv_ns, log_ns, rate))
    k = int(np.ceil(0.01 * len(errors))) + STALL_INTERVALS
    bound = 2e6 + 2 * jitter.p99_ns
    assert errors[-k - 1] < bound, (errors[-k - 1], jitter.p99_ns, errors[-k - 1:].tolist())


def test_rate_1_same_messages_and_intervals(domain, tmp_path, log):
    with SchedulerJitter() as jitter:
        got, progress, reader = run_replay(domain, tmp_path, log)
    for topic in TYPES:
        recorded = list(reader.messages([topic]))
        received = got['messages'][topic]
        assert len(received) == len(recorded), topic
        assert [bytes.fromhex(h) for _, h in received] == [m.data for m in recorded]
    pose_log = [m.log_time_ns for m in reader.messages(['/pose'])]
    sent = got['source_ns']['/pose']
    want_span = pose_log[-1] - pose_log[0]
    assert abs((sent[-1] - sent[0]) - want_span) < 0.02 * want_span + 2 * jitter.p99_ns
    assert_intervals_kept(jitter, sent, pose_log, 1.0)
    assert got['publisher_qos']['/goal_pose'][0]['durability'] == 'transient_local'
    assert got['publisher_qos']['/pose'][0]['reliability'] == 'reliable'
    assert 'replay:' in progress and '100.0%' in progress and 'Traceback' not in progress


def test_rate_10_is_ten_times_faster(domain, tmp_path, log):
    with SchedulerJitter() as jitter:
        got, _, reader = run_replay(domain, tmp_path, log, '--rate', 10)
    received = got['messages']['/pose']
    pose_log = [m.log_time_ns for m in reader.messages(['/pose'])]
    assert len(received) == len(pose_log)
    assert [bytes.fromhex(h) for _, h in received] == [m.data for m in reader.messages(['/pose'])]
    # Ten times faster: the whole replay takes a tenth of the recorded span (within 5%, plus
    # what the machine's scheduling adds), and each interval is a tenth of the recorded one,
    # by the times the replay published them (the module's docstring says why not the
    # receive times).
    sent = got['source_ns']['/pose']
    replay_span = sent[-1] - sent[0]
    want_span = (pose_log[-1] - pose_log[0]) / 10
    assert abs(replay_span - want_span) < 0.05 * want_span + 2 * jitter.p99_ns, \
        (replay_span, want_span, jitter.p99_ns)
    assert_intervals_kept(jitter, sent, pose_log, 10.0)


def test_topics_start_offset_and_clock(domain, tmp_path, log):
    reader = logio.LogReader(log)
    start = reader.start_ns + 1_000_000_000
    want = [m for m in reader.messages(['/forcing']) if m.log_time_ns >= start]
    topics = {'/forcing': TYPES['/forcing'], '/clock': 'rosgraph_msgs/msg/Clock@best_effort'}
    out = tmp_path / 'received.json'
    with receiver(domain, out, 0, topics, timeout=60) as rx:
        with replay(domain, log, '--wait-for-subscribers', 15, '--topics', 'forcing',
                    '--start-offset', 1.0, '--clock', 200, '--rate', 2) as rp:
            assert rp.wait(timeout=60) == 0, rp.describe()
        rx.send_signal(signal.SIGINT)
        assert rx.wait(timeout=15) == 0, rx.describe()
    got = json.loads(out.read_text())['messages']
    assert [bytes.fromhex(h) for _, h in got['/forcing']] == [m.data for m in want]
    from rosgraph_msgs.msg import Clock
    clocks = [serialization.deserialize_message(bytes.fromhex(h), Clock).clock
              for _, h in got['/clock']]
    ns = [c.sec * 10**9 + c.nanosec for c in clocks]
    assert len(ns) > 50  # 200 Hz over 1 s of wall time
    assert ns == sorted(ns) and start <= ns[0] and ns[-1] <= reader.end_ns


def test_loop_repeats_until_stopped(domain, tmp_path, log):
    reader = logio.LogReader(log)
    n = reader.counts()['/forcing']
    out = tmp_path / 'received.json'
    topics = {'/forcing': TYPES['/forcing']}
    with receiver(domain, out, 2 * n + 1, topics) as rx:
        with replay(domain, log, '--wait-for-subscribers', 15, '--topics', '/forcing',
                    '--loop', '--rate', 20) as rp:
            assert rx.wait(timeout=30) == 0, rx.describe()
            assert rp.popen.poll() is None  # still looping
            rp.send_signal(signal.SIGINT)
            assert rp.wait(timeout=15) == 0, rp.describe()
    got = json.loads(out.read_text())['messages']['/forcing']
    data = [m.data for m in reader.messages(['/forcing'])]
    assert [bytes.fromhex(h) for _, h in got[:2 * n]] == data + data


def test_bad_logs_fail_fast_with_one_line(domain, tmp_path, log):
    data = (log / 'run_0.mcap').read_bytes()
    (tmp_path / 'empty.mcap').write_bytes(b'')
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) - 100])
    (tmp_path / 'dir').mkdir()
    cases = [(tmp_path / 'missing', 'no such file'), (tmp_path / 'empty.mcap', 'empty'),
             (tmp_path / 'cut.mcap', 'truncated'), (tmp_path / 'dir', 'no .mcap'),
             (log, '--rate')]
    procs = [replay(domain, path, *(['--rate', 0] if words == '--rate' else []))
             for path, words in cases]
    for proc, (_, words) in zip(procs, cases):
        with proc:
            assert proc.wait(timeout=20) == 2, proc.describe()
            err = proc.stderr.strip()
            assert words in err and '\n' not in err and 'Traceback' not in err, err
