"""Simulated time as fast as asked: the dynamics node owning /clock at high real-time factors,
the closed loop at 1000x, its log and its replay. Real processes, real DDS on loopback.

Timing here is measured, not assumed: the achieved factor is the slope of the /clock values
against the times another process received them (its lower envelope, so that the receiver's
own delays do not count), and the tolerance is the issue's 10 %, which the loaded 2-core machine
keeps with a wide margin (bench/bench_real_time.py prints the factors achieved). Expected
motion comes from the core, run independently of the node.
"""
from __future__ import annotations

import json
import math
import re
import signal
import time

import pytest


from geometry_msgs.msg import PoseStamped, Vector3Stamped  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.config import DYNAMICS_PARAMS, load_params_file  # noqa: E402
from bd_ros.core.world.build import make_simulator  # noqa: E402
from closed_loop import CONFIG, run_closed_loop  # noqa: E402
from ros_helpers import (Proc, domain_id_lease, python_module,  # noqa: E402
                         ros_env, start_receiver, wait_for, wait_for_output)
from test_dynamics_node import Client, diag_of, state  # noqa: E402

TIMEOUT = 20.0          # s, start-up on a loaded machine
#: The window over which the dynamics node measures its achieved rates (RateMeter's default).
RATE_WINDOW_S = 2.0
FACTOR_TOLERANCE = 0.1  # the "within 10 %"
MAX_TICK_RATE_HZ = next(p.default for p in DYNAMICS_PARAMS if p.name == 'max_tick_rate_hz')


@pytest.fixture(scope='module')
def client(domain):
    c = Client(domain, name='real_time_client')
    c.sub('/pose', PoseStamped, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    c.sub('/clock', ClockMsg, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    c.sub('/forcing_applied', Vector3Stamped,
          QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL))
    from diagnostic_msgs.msg import DiagnosticArray
    c.sub('/diagnostics', DiagnosticArray)
    yield c
    c.close()


def all_diags(client, node_fqn: str, t0: float) -> list[dict]:
    """Key/values of every /diagnostics status of ``node_fqn`` received after ``t0``, in
    order (with ``_stamp_ns``, the array's stamp)."""
    out = []
    for arr in client.since('/diagnostics', t0):
        for st in arr.status:
            if st.name == f'{node_fqn}: dynamics':
                kv = {k.key: k.value for k in st.values}
                kv['_stamp_ns'] = conv.stamp_from_msg(arr.header.stamp)
                out.append(kv)
    return out


def shipped_node(*params: str) -> list[str]:
    """The dynamics node with config/bd_ros.yaml, owning /clock, plus ``params``."""
    args = ['--ros-args', '--params-file', str(CONFIG), '-p', 'publish_clock:=true']
    for p in params:
        args += ['-p', p]
    return python_module('bd_ros.nodes.dynamics_node', *args)


def clock_factor(samples: list[tuple[float, int]]) -> float:
    """Simulated seconds per wall second from ``(receipt time s, /clock ns)``: with
    ``c = F t_published``, the least delayed messages of the first and the last quarter (the
    lower envelope of ``recv - c / F``) give the slope, whatever the receiver's own delays."""
    guess = (samples[-1][1] - samples[0][1]) * 1e-9 / (samples[-1][0] - samples[0][0])
    quarter = max(1, len(samples) // 4)
    head = min(samples[:quarter], key=lambda s: s[0] - s[1] * 1e-9 / guess)
    tail = min(samples[-quarter:], key=lambda s: s[0] - s[1] * 1e-9 / guess)
    return (tail[1] - head[1]) * 1e-9 / (tail[0] - head[0])


def measure_clock(client: Client, wall_s: float) -> float:
    t0 = time.monotonic()
    wait_for(lambda: time.monotonic() - t0 > wall_s, wall_s + 5)
    samples = [(t, conv.stamp_from_msg(m.clock)) for t, m in list(client.msgs['/clock'])
               if t >= t0]
    assert len(samples) > 20, len(samples)
    return clock_factor(samples)


@pytest.mark.parametrize('factor', [100.0, 1000.0])
def test_the_shipped_configuration_runs_at_the_factor_asked(domain, client, factor):
    """At 50 Hz, 100x and 1000x need 5000 and 50000 ticks of 20 ms a wall second: the node
    runs max_tick_rate_hz longer ticks instead, exact at every stamp (the averaged model
    from each received pose reproduces the next), and says what it achieves."""
    # The shipped initial forcing holds for its whole run here (the shipped forcing_timeout_s
    # would end it after 30 simulated seconds, a fraction of a wall second at these factors).
    with Proc(shipped_node(f'real_time_factor:={factor!r}', 'forcing_timeout_s:=0.0'),
              env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/pose', 5, time.monotonic(), timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        t_measure = time.monotonic()
        achieved = measure_clock(client, 3.0)
        assert achieved == pytest.approx(factor, rel=FACTOR_TOLERANCE), achieved
        diag = diag_of(client, '/dynamics_node', time.monotonic(), timeout=5.0)
        reported = float(diag['achieved_real_time_factor'])
        assert reported == pytest.approx(factor, rel=FACTOR_TOLERANCE), diag
        # Stamps come factor / max_tick_rate_hz apart (more than 1 / update_rate_hz), or
        # further when the loaded machine runs fewer ticks; the node says which.
        interval = float(diag['stamp_interval_s'])
        tick_rate = float(diag['achieved_tick_rate_hz'])
        assert interval == pytest.approx(reported / tick_rate, rel=1e-6)
        assert interval >= 0.9 * factor / MAX_TICK_RATE_HZ > 1.0 / 50.0
        assert 'not achieved' not in proc.stderr
        poses = [state(m) for m in client.since('/pose', t_measure)]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0, proc.describe()
    values = load_params_file(str(CONFIG), 'dynamics_node')
    gaps = [b[0] - a[0] for a, b in zip(poses, poses[1:])]
    assert min(gaps) > 0
    assert sorted(gaps)[len(gaps) // 2] * 1e-9 == pytest.approx(interval, rel=0.5)
    for a, b in list(zip(poses, poses[1:]))[::max(1, len(poses) // 50)]:
        sim = make_simulator(values, pose=a[1:])
        sim.advance((b[0] - a[0]) * 1e-9)
        x, y, h = sim.pose
        step = math.hypot(b[1] - a[1], b[2] - a[2])
        assert math.hypot(x - b[1], y - b[2]) <= 1e-6 * step + 1e-15
        assert abs(math.remainder(h - b[3], 2 * math.pi)) < 1e-9


def test_a_model_that_cannot_keep_up_slows_time_and_says_so(domain, client):
    """The full model at 1000x: simulated time slows down to what the node achieves (never
    lagging behind its stamps), the log says so once with that factor, the diagnostics say
    it continuously, and the state at every stamp is the core's full model run from the
    time origin (forcing_applied's start)."""
    t_start = time.monotonic()
    with Proc(shipped_node('model:=full', 'real_time_factor:=1000.0'),
              env=ros_env(domain)) as proc:
        try:
            client.wait_msgs('/pose', 5, t_start, timeout=TIMEOUT)
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        achieved = measure_clock(client, 3.0)
        warning = wait_for_output(proc, "real_time_factor 1000 is not achieved", timeout=15)
        assert warning
        diag = diag_of(client, '/dynamics_node', time.monotonic(), timeout=5.0)
        time.sleep(2.0)         # more diagnostics; the warning must not repeat
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0, proc.describe()
        err = proc.stderr
    assert achieved < (1 - FACTOR_TOLERANCE) * 1000.0
    assert err.count('is not achieved') == 1, err
    logged = float(re.search(r'simulated time runs at ([0-9.e+]+)x', err).group(1))
    reported = float(diag['achieved_real_time_factor'])
    # Three measurements of one rate over different windows of a loaded machine: within 30 %.
    assert logged == pytest.approx(achieved, rel=0.3) and reported == pytest.approx(
        achieved, rel=0.3), (logged, reported, achieved)
    assert float(diag['stamp_interval_s']) > 0
    # Exact at its stamps: the core's full model from the time origin.
    origin = [conv.stamp_from_msg(m.header.stamp) for m in client.since('/forcing_applied',
                                                                           t_start)]
    assert origin, 'no forcing_applied received'
    t0 = origin[0]
    poses = sorted({state(m) for m in client.since('/pose', t_start)})
    values = dict(load_params_file(str(CONFIG), 'dynamics_node'), model='full')
    sim = make_simulator(values)
    t = t0
    worst = 0.0
    for stamp, x, y, h in poses[:: max(1, len(poses) // 100)]:
        sim.advance((stamp - t) * 1e-9)
        t = stamp
        sx, sy, sh = sim.pose
        worst = max(worst, math.hypot(sx - x, sy - y))
        assert abs(math.remainder(sh - h, 2 * math.pi)) < 1e-6
    travelled = math.hypot(poses[-1][1] - poses[0][1], poses[-1][2] - poses[0][2])
    assert worst <= 1e-5 * travelled + 1e-12, (worst, travelled)


def test_the_closed_loop_at_1000x_holds_its_course_records_everything_and_replays(tmp_path):
    """The dynamics node, heading controller and recorder at 1000x: the course goal held
    within 1 degree (measured from the logged poses), the controller's reported control rate
    equal to the updates in its log, every pose the node counts published in the log, and
    replay_node --clock plays the log back with its simulated time."""
    with domain_id_lease() as domain:   # its own: no other subscriber to the topics
        closed_loop_at_1000x(domain, tmp_path)


def closed_loop_at_1000x(domain: int, tmp_path) -> None:
    # Settling: the course goal within 1 degree after 1000 simulated seconds (some 40 time
    # constants of the robot; the loop, updated a few times a time constant, settles slower
    # than at a low factor).
    run = run_closed_loop(domain, tmp_path / 'loop', 1000.0, settle_sim_s=1000.0,
                          measure_wall_s=5.0)
    assert run.achieved_factor == pytest.approx(1000.0, rel=FACTOR_TOLERANCE)
    assert run.course_errors_rad, 'no course measured'
    assert math.degrees(run.max_course_error_rad) <= 1.0, run.course_errors_rad
    # The controller's own rate: it cannot run 10 updates per simulated second (10000 a
    # wall second); what it reports matches what it did. Two measurements over different
    # windows (its last 2 s, the whole measurement) of a loaded machine: within 50 %.
    rate = run.reported_control_rate_hz
    assert rate == pytest.approx(run.control_updates_per_sim_s, rel=0.5), run
    assert 'control_rate_hz 10 is not achieved' in run.outputs['heading_controller_node']
    assert run.published > 100 and run.recorded == run.published, run
    # Replay the last 1500 simulated seconds of the log with its /clock, at 500x (some 250
    # poses a wall second: a rate the receiver keeps up with on a loaded machine).
    from bd_ros import logio
    reader = logio.LogReader(run.log_path)
    offset_s = max(0.0, round((reader.end_ns - reader.start_ns) * 1e-9 - 1500.0))
    want = list(reader.messages(['/pose'], start_ns=reader.start_ns + int(offset_s * 1e9)))
    out = tmp_path / 'received.json'
    env = ros_env(domain)
    topics = ['/pose=geometry_msgs/msg/PoseStamped',
              '/clock=rosgraph_msgs/msg/Clock@best_effort']
    with start_receiver(topics, out, env, timeout=60) as rx:
        with Proc(python_module('bd_ros.nodes.replay_node', str(run.log_path), '--topics',
                                'pose', '--clock', '200', '--rate', '500',
                                '--start-offset', repr(offset_s), '--wait-for-subscribers',
                                '15'), env=env) as rp:
            assert rp.wait(timeout=60) == 0, rp.describe()
        rx.send_signal(signal.SIGINT)
        assert rx.wait(timeout=15) == 0, rx.describe()
    got = json.loads(out.read_text())['messages']
    assert [bytes.fromhex(h) for _, h in got['/pose']] == [m.data for m in want]
    # /clock follows the log time (the recorder's simulated time) over the part replayed.
    clocks = [conv.stamp_from_msg(deserialize_message(bytes.fromhex(h), ClockMsg).clock)
              for _, h in got['/clock']]
    assert clocks == sorted(clocks) and len(clocks) > 50
    # (It ticks at 200 Hz of wall time: 2.5 s of log time at 500x, at most one tick beyond
    # either end.)
    tick_ns = 500 * 10**9 // 200
    assert want[0].log_time_ns - tick_ns <= clocks[0] and clocks[-1] <= reader.end_ns + tick_ns
    assert clocks[-1] - clocks[0] >= 0.8 * (reader.end_ns - want[0].log_time_ns)


def test_on_the_wall_clock_the_node_reports_the_tick_rate_it_achieves(domain, client):
    """No publish_clock, 1 kHz: the diagnostics report the ticks a second the node achieves
    (its own published count over the wall time between two diagnostics agrees) and a
    real-time factor of 1."""
    with Proc(python_module('bd_ros.nodes.dynamics_node', '--ros-args', '--params-file',
                            str(CONFIG), '-p', 'update_rate_hz:=1000.0'),
              env=ros_env(domain)) as proc:
        try:
            first = diag_of(client, '/dynamics_node', time.monotonic(), timeout=TIMEOUT,
                            pred=lambda kv: kv['achieved_tick_rate_hz'] != 'nan')
        except AssertionError:
            raise AssertionError(proc.describe()) from None
        t_first = time.monotonic()
        time.sleep(3.0)
        last = diag_of(client, '/dynamics_node', time.monotonic(), timeout=5.0)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0, proc.describe()
    # The node's rate is measured over its last RATE_WINDOW_S of wall time: count its published
    # ticks over the same window, between the last diagnostics and the one nearest that
    # window's start (on the wall clock the diagnostics' stamps are wall-clock times). Rates
    # over different windows of a loaded machine may differ by far more than the meter errs.
    earlier = [kv for kv in all_diags(client, '/dynamics_node', t_first)
               if kv['_stamp_ns'] <= last['_stamp_ns'] - 0.5 * RATE_WINDOW_S * 1e9]
    assert earlier, 'no diagnostics a window before the last'
    first = min(earlier, key=lambda kv: abs(kv['_stamp_ns'] - last['_stamp_ns']
                                            + RATE_WINDOW_S * 1e9))
    counted = (int(last['published_ticks']) - int(first['published_ticks'])) / (
        (last['_stamp_ns'] - first['_stamp_ns']) * 1e-9)
    # The same window, up to a diagnostics period at its start: within 20 %.
    assert float(last['achieved_tick_rate_hz']) == pytest.approx(counted, rel=0.2)
    assert float(last['achieved_real_time_factor']) == pytest.approx(1.0, rel=FACTOR_TOLERANCE)
    assert float(last['stamp_interval_s']) == pytest.approx(
        float(last['achieved_real_time_factor']) / float(last['achieved_tick_rate_hz']),
        rel=1e-9)


def test_a_recorder_stalled_for_half_a_second_at_1000x_loses_no_pose(domain, client, tmp_path):
    """At 1000x the node publishes some 500 poses a wall second. A recorder process that stops
    running for half a second (SIGSTOP: none of its threads runs or acknowledges) still logs
    every pose the node counts published (``published_ticks`` of its diagnostics, one a wall
    second): the node's publishers keep what such a stall leaves unacknowledged. (The stall
    lasts until it has spanned 300 simulated seconds: half a second of wall time, or more when
    a loaded machine slows the node.)"""
    from closed_loop import count_loss, read_log
    log_path = tmp_path / 'log'
    env = ros_env(domain)

    def sim_now_s() -> float:
        return conv.stamp_from_msg(client.msgs['/clock'][-1][1].clock) * 1e-9
    with Proc(python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p',
                            f'output:={log_path}', '-p', 'use_sim_time:=true'), env=env) as rec:
        wait_for_output(rec, 'recording to', timeout=TIMEOUT)
        t0 = time.monotonic()
        with Proc(shipped_node('real_time_factor:=1000.0', 'forcing_timeout_s:=0.0'),
                  env=env) as dyn:
            wait_for_output(rec, 'recording /pose', timeout=TIMEOUT)
            client.wait_msgs('/clock', 5, t0, timeout=TIMEOUT)
            time.sleep(1.5)
            stall = [sim_now_s()]
            rec.popen.send_signal(signal.SIGSTOP)
            # Half a second, longer if a loaded machine slows the node's clock: until the
            # stall has spanned 300 simulated seconds (3.5 s at most: 1,750 poses, within the
            # publishers' depth).
            stop = time.monotonic()
            while time.monotonic() - stop < 0.5 or (sim_now_s() - stall[0] <= 300.0
                                                    and time.monotonic() - stop < 3.5):
                time.sleep(0.05)
            rec.popen.send_signal(signal.SIGCONT)
            resumed = time.monotonic()
            stall.append(sim_now_s())
            # Two of the node's diagnostics after the stall (one a wall second, or fewer on a
            # loaded machine): the second was published after it.
            for _ in range(2):
                diag_of(client, '/dynamics_node', time.monotonic(), timeout=TIMEOUT)
            # And two of Fast DDS's heartbeat periods (3 s) after it: what the stopped
            # recorder's full socket buffers dropped is sent again only when it answers a
            # heartbeat, and the node must still be there to send it.
            time.sleep(max(0.0, resumed + 6.0 - time.monotonic()))
            dyn.send_signal(signal.SIGINT)
            assert dyn.wait(10) == 0, dyn.describe()
        # Stopped once it has written what it had queued (the backlog of the stall takes a
        # loaded machine seconds).
        rec.wait_idle()
        rec.send_signal(signal.SIGINT)
        assert rec.wait(15) == 0, rec.describe()
    log = read_log(log_path)
    # The node's diagnostics recorded before and after the stall bracket it.
    before = [t for t, _ in log['diagnostics'] if t < stall[0]]
    after = [t for t, _ in log['diagnostics'] if t > stall[1]]
    assert before and after, (stall, [t for t, _ in log['diagnostics']])
    published, recorded = count_loss(log, before[-1], after[-1])
    assert stall[1] - stall[0] > 300.0 and published > 500, (stall, published)
    assert recorded == published, (published, recorded)
