"""``bd-sim --forcing-from <log>``: exact replay of a recorded run from ``forcing_applied``.

The live tests record real runs (``dynamics_node``, ``recorder_node``, real DDS) and re-simulate
them with the installed ``bd-sim``: on the wall clock with the heading controller commanding
(commands arrive between ticks, at times no pose stamp holds) and on the node's own simulated
time. Every logged pose is reproduced to under 1e-9 m and 1e-9 rad, and the same log replayed
with its forcings one tick late is not (the check can fail).

Logs written here in-process with the core's tick (:class:`~bd_ros.core.world.ticker.DynamicsTicker`)
check what a live run cannot control: the watchdog, a recorder that started late, a clock that
goes back, a log that does not match its configuration, a log from before ``forcing_applied``,
and bad input of every kind, including ``bd-sim --forcing-from`` with rclpy and every message
package unimportable.
"""
from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

import rclpy  # noqa: E402

import ros_helpers as rh  # noqa: E402
import ros_free  # noqa: E402
from bd_ros import conversions as conv  # noqa: E402
from bd_ros import forcing_replay, logio  # noqa: E402
from bd_ros.config import DYNAMICS_PARAMS, validate_values  # noqa: E402
from bd_ros.core.world.ticker import DynamicsTicker  # noqa: E402

BD_SIM = Path(sys.executable).parent / 'bd-sim'
#: A fast robot (10x the default excess mass): at (100, 40) m/s^2 a few um/s, so a forcing
#: applied one tick late moves the poses by ~1e-8 m, far above the 1e-9 m of the claim.
FAST = {'excess_mass_kg': 8e-11}
#: What the test publisher commands: [a, b, stiffness]; the third is above max_amplitude_m_s2
#: (500) and is rejected by the node: it is never applied.
COMMANDS = [(100.0, 40.0, 9.5e-6), (-80.0, 60.0, 9.5e-6), (900.0, 0.0, 9.5e-6),
            (50.0, -100.0, 2e-5), (120.0, 0.0, 4e-6)]
REJECTED = {2}
EXACT = 1e-9        # m and rad: what the replay reproduces


def bd_sim(*args) -> subprocess.CompletedProcess:
    assert BD_SIM.exists(), f'console script {BD_SIM} is not installed (pip install -e .)'
    return subprocess.run([str(BD_SIM), *map(str, args)], capture_output=True, text=True,
                          timeout=120, env=rh.ros_env(0), cwd=str(rh.REPO_ROOT))


call = rh.bd_sim_in_process


def replay_json(log, run=call) -> dict:
    r = run('--forcing-from', log, '--json')
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def one_tick_late(log: forcing_replay.ReplayLog, tick_ns: int) -> dict:
    """The log replayed with every forcing after the first applied a tick later than it was."""
    late = [log.applied[0]] + [(t + tick_ns, f) for t, f in log.applied[1:]]
    return forcing_replay.replay(replace(log, applied=late))


# --------------------------------------------------------------------------- live runs

def _context(domain_id: int):
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    return context, rclpy.create_node('test_forcing_publisher', context=context)


class _AppliedAndPoses:
    """What the dynamics node says it applied (``forcing_applied``) and the stamps of its
    ``pose``, received by the test's node (spun on demand)."""

    def __init__(self, node):
        from geometry_msgs.msg import PoseStamped, Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor

        from bd_ros.nodes.qos import FORCING_APPLIED_QOS
        self.applied: list[tuple[int, tuple]] = []
        self.poses: list[int] = []
        node.create_subscription(
            Vector3Stamped, 'forcing_applied', lambda m: self.applied.append(
                (conv.stamp_from_msg(m.header.stamp), (m.vector.x, m.vector.y, m.vector.z))),
            FORCING_APPLIED_QOS)
        node.create_subscription(PoseStamped, 'pose', lambda m: self.poses.append(
            conv.stamp_from_msg(m.header.stamp)), 10)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def wait_motion(self, forcing, sim_s: float, timeout: float = 20.0) -> None:
        """Until a pose stamped ``sim_s`` simulated seconds after ``forcing`` was applied
        (``None``: after the latest pose received when called) has come."""
        start: list = []

        def origin():
            if forcing is not None:
                return next((t for t, f in reversed(self.applied) if f == tuple(forcing)),
                            None)
            if not start and self.poses:
                start.append(self.poses[-1])
            return start[0] if start else None

        def done():
            self.executor.spin_once(timeout_sec=0.02)
            t = origin()
            return t is not None and self.poses[-1] >= t + int(sim_s * 1e9)
        rh.wait_for(done, timeout, interval=0.0,
                    what=f'{sim_s} simulated s under {forcing or "the forcing in force"}')


def _record(tmp_path, params: dict, publish, topics='[forcing, forcing_applied, pose]',
            controller: bool = False) -> Path:
    """Run the dynamics node (and the heading controller) with ``params`` while a recorder
    records ``topics``; ``publish(node, recorder)`` drives the run. Returns the log."""
    params_file = tmp_path / 'robot.yaml'
    doc = {'dynamics_node': {'ros__parameters': params}}
    if controller:
        doc['heading_controller_node'] = {'ros__parameters': dict(FAST)}
    params_file.write_text(yaml.safe_dump(doc))
    out = tmp_path / 'run'
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    with rh.domain_id_lease() as domain:
        env = rh.ros_env(domain)
        rec_args = rh.python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p',
                                    f'output:={out}', '-p', f'topics:={topics}')
        procs = [rh.Proc(rec_args, env=env),
                 rh.Proc([exe, '--ros-args', '--params-file', str(params_file)], env=env)]
        if controller:
            procs.append(rh.Proc(rh.python_module('bd_ros.nodes.heading_controller_node',
                                                  '--ros-args', '--params-file',
                                                  str(params_file)), env=env))
        rec = procs[0]
        try:
            context, node = _context(domain)
            try:
                for what in ('recording /pose', 'recording /forcing_applied',
                             'stored the parameters of /dynamics_node'):
                    rh.wait_for_output(rec, what, timeout=20)
                publish(node, rec)
            finally:
                node.destroy_node()
                context.try_shutdown()
            rec.send_signal(signal.SIGINT)
            assert rec.wait(timeout=15) == 0, rec.describe()
            for p in procs[1:]:
                p.send_signal(signal.SIGINT)
                assert p.wait(timeout=10) == 0, p.describe()
        finally:
            for p in procs:
                p.__exit__(None, None, None)
    return out


def test_replay_of_a_wall_clock_run_with_the_heading_controller_is_exact(tmp_path):
    """Commands of the closed loop arrive at any time between the 50 Hz ticks."""
    def publish(node, rec):
        from std_msgs.msg import Float64
        rh.wait_for_output(rec, 'recording /forcing_schedule', timeout=20)  # the controller's
        pub = node.create_publisher(Float64, 'heading_goal', 10)
        rh.wait_for(lambda: pub.get_subscription_count() >= 1, timeout=10,
                    what='the controller subscribed to heading_goal')
        pub.publish(Float64(data=2.0))
        time.sleep(2.0)
        pub.publish(Float64(data=-1.0))
        time.sleep(2.0)

    out = _record(tmp_path, dict(FAST, model='averaged', update_rate_hz=50.0), publish,
                  topics='[forcing_schedule, forcing_applied, pose]', controller=True)
    doc = replay_json(out, run=bd_sim)       # the installed console script
    counts = logio.LogReader(out).counts()
    assert counts['/forcing_schedule'] >= 20           # the controller at 10 Hz for 4 s
    # Most of them take effect (are replayed): a node whose tick comes late on a loaded
    # machine applies only the latest of the schedules that came in between.
    assert len(doc['applications']) >= counts['/forcing_schedule'] // 2 > 0
    assert doc['model'] == 'averaged' and doc['poses'] > 150
    assert doc['max_position_difference'] < EXACT, doc
    assert doc['max_heading_difference'] < EXACT, doc
    late = one_tick_late(forcing_replay.load_log(out), 20_000_000)
    assert late['max_position_difference'] > 10 * EXACT, late


def test_replay_of_a_run_on_its_own_simulated_time_is_exact(tmp_path):
    """publish_clock at 50x real time; one command is rejected by the node and not applied."""
    def publish(node, rec):
        from std_msgs.msg import Float64MultiArray
        pub = node.create_publisher(Float64MultiArray, 'forcing', 10)
        rh.wait_for(lambda: pub.get_subscription_count() >= 2, timeout=10,
                    what='the node and the recorder subscribed to forcing')
        seen = _AppliedAndPoses(node)
        seen.wait_motion(None, 2.0)
        for i, forcing in enumerate(COMMANDS):
            pub.publish(Float64MultiArray(data=list(forcing)))
            # Some simulated motion under each command before the next, and after the last
            # before the recorder stops, measured on the node's own stamps (a fixed wall-time
            # wait is load-dependent: a starved node once applied four commands in one tick).
            seen.wait_motion(None if i in REJECTED else forcing, 10.0)

    out = _record(tmp_path, dict(FAST, model='averaged', update_rate_hz=20.0,
                                 publish_clock=True, real_time_factor=50.0), publish)
    doc = replay_json(out)
    assert logio.LogReader(out).counts()['/forcing'] == len(COMMANDS)
    assert doc['config_source'] == 'query:/dynamics_node'
    applied = [tuple(a['forcing']) for a in doc['applications']]
    assert applied == [(0.0, 0.0, 9.5e-6)] + [c for i, c in enumerate(COMMANDS)
                                              if i not in REJECTED]
    assert doc['end_time'] - doc['start_time'] > 40.0          # simulated seconds
    assert doc['max_position_difference'] < EXACT, doc
    assert doc['max_heading_difference'] < EXACT, doc
    late = one_tick_late(forcing_replay.load_log(out), 50_000_000)
    assert late['max_position_difference'] > 10 * EXACT, late


def test_replay_of_a_schedule_run_in_lockstep_is_exact(tmp_path):
    """A schedule of three segments (switches inside ticks) in lockstep at 50x: the log holds
    the schedule as sent (decoded by mcap-ros2-support) and every switch on forcing_applied,
    and the replay reproduces the logged poses exactly."""
    from bd_ros.conversions import forcing_schedule_to_msg
    from bd_ros.core.world.schedule import ForcingSchedule
    from trajectory_msgs.msg import JointTrajectory
    segments = [(1.2345, (100.0, 40.0, 9.5e-6)), (0.7662, (-80.0, 60.0, 2e-5)),
                (1.1111, (120.0, -30.0, 5e-6))]

    def publish(node, rec):
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        pub = node.create_publisher(JointTrajectory, 'forcing_schedule', 10)
        rh.wait_for(lambda: pub.get_subscription_count() >= 2, timeout=10,
                    what='the node and the recorder subscribed to forcing_schedule')
        # The recorder's pose subscription must be delivering before the schedule starts (a
        # log whose first pose comes after the first switch replays from that pose on): this
        # node's own, made after the recorder's, receiving poses says the publisher is matched.
        got = []
        node.create_subscription(PoseStamped, 'pose', lambda msg: got.append(msg), 10)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        rh.wait_for(lambda: executor.spin_once(timeout_sec=0.05) or len(got) >= 3, timeout=10,
                    what='poses received')
        executor.remove_node(node)
        # The run is over when the node applies the hold at the schedule's end (then time
        # waits, in lockstep), and the recorder has taken what it was sent.
        from geometry_msgs.msg import Vector3Stamped
        final = (0.0, 0.0, segments[-1][1][2])
        applied = []
        node.create_subscription(Vector3Stamped, 'forcing_applied',
                                 lambda m: applied.append((m.vector.x, m.vector.y, m.vector.z)),
                                 10)
        executor.add_node(node)
        pub.publish(forcing_schedule_to_msg(ForcingSchedule.from_segments(segments)))
        rh.wait_for(lambda: executor.spin_once(timeout_sec=0.05) or final in applied,
                    timeout=60, what="the node's hold at the schedule's end")
        executor.remove_node(node)
        rec.wait_idle()

    # lockstep_timeout_s: time stays at the start until the schedule, however long a loaded
    # machine takes to bring the recorder and the subscriptions up (past the default 10 s,
    # the node goes on with the forcing in force).
    out = _record(tmp_path, dict(FAST, model='averaged', update_rate_hz=20.0,
                                 publish_clock=True, real_time_factor=50.0, lockstep=True,
                                 lockstep_timeout_s=120.0),
                  publish, topics='[forcing_schedule, forcing_applied, pose]')
    doc = replay_json(out)
    applied = [tuple(a['forcing']) for a in doc['applications']]
    # In lockstep time waits at its start for the first schedule: the forcing in force at the
    # start acted for no time, and the replay starts with the schedule's first.
    assert applied == [f for _, f in segments] + [(0.0, 0.0, segments[-1][1][2])]
    assert doc['max_position_difference'] < EXACT, doc
    assert doc['max_heading_difference'] < EXACT, doc
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    mcap_file = next(Path(out).glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        sent = [m for _, _, _, m in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=['/forcing_schedule'])]
    assert len(sent) == 1 and list(sent[0].joint_names) == ['a', 'b', 'stiffness']
    assert [tuple(p.positions) for p in sent[0].points[:-1]] == [f for _, f in segments]


# --------------------------------------------------------------------------- logs made here

def write_ticker_log(path, arrivals, n_ticks=300, tick_ns=20_000_000, seed=3, offset_m=0.0,
                     offset_from=150, first_pose=0, first_applied=0, restart_at=None,
                     **params) -> dict:
    """A log like the recorder's of a dynamics node on a continuous clock, written with the
    core's tick: ``arrivals`` maps a tick index to ``(forcing, fraction)``, the command
    arriving ``fraction`` of the way through that tick's interval. ``offset_m`` shifts the
    logged x of the poses from tick ``offset_from`` on (a log that the configuration does not
    explain); the recorder receives poses from tick ``first_pose`` and forcing_applied from
    tick ``first_applied`` on (only the one in force at that tick, then all: transient local);
    ``restart_at``: the clock goes back by 10 s at that tick."""
    from rclpy.serialization import serialize_message
    rng = random.Random(seed)
    values = validate_values(DYNAMICS_PARAMS, dict(FAST, **params))
    ticker = DynamicsTicker(values)
    w = logio.LogWriter(path)
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'source': 'test', **values})
    pose_ch = w.add_topic('/pose', 'geometry_msgs/msg/PoseStamped')
    applied_ch = w.add_topic('/forcing_applied', 'geometry_msgs/msg/Vector3Stamped')
    prev = 7 * 10**9
    in_force = None
    for i in range(n_ticks):
        now = prev + tick_ns + rng.randint(-tick_ns // 4, tick_ns // 4) if i else prev
        if i == restart_at:
            now -= 10 * 10**9
        if i in arrivals:
            forcing, fraction = arrivals[i]
            try:
                ticker.command_forcing(forcing, prev + int(fraction * (now - prev)))
            except ValueError:
                pass                    # rejected, as the node does
        ticker.tick(now)
        received = 10**12 + i * tick_ns     # the recorder's clock, which never goes back
        applied = ticker.take_applied()
        if i == first_applied and in_force is not None:
            applied.insert(0, in_force)     # what a late subscriber gets first: the latched
        if i >= first_applied:
            for a in applied:
                w.write(applied_ch, serialize_message(conv.forcing_applied_to_msg(
                    a.t_ns, a.forcing, 'odom')), received + 300_000)
        in_force = applied[-1] if applied else in_force
        x, y, h = ticker.sim.pose
        if i >= offset_from:
            x += offset_m
        if i >= first_pose:
            msg = conv.pose_stamped_to_msg((x, y, h), ticker.state_ns, 'odom')
            w.write(pose_ch, serialize_message(msg), received + 400_000, ticker.state_ns)
        prev = now
    w.close()
    return values


ARRIVALS = {20: (COMMANDS[0], 0.37), 90: (COMMANDS[1], 0.81), 150: (COMMANDS[2], 0.5),
            200: (COMMANDS[3], 0.05), 201: (COMMANDS[4], 0.6)}


def test_commands_between_ticks_and_the_watchdog_replay_exactly(tmp_path):
    write_ticker_log(tmp_path / 'between', ARRIVALS, forcing_timeout_s=1.0)
    doc = replay_json(tmp_path / 'between')
    # The start, four commands (one rejected), each followed by the watchdog's zeroing 1 s
    # later unless the next command comes first.
    zero, zero_soft = (0.0, 0.0, 9.5e-6), (0.0, 0.0, 4e-6)
    assert [tuple(a['forcing']) for a in doc['applications']] == [
        zero, COMMANDS[0], zero, COMMANDS[1], zero, COMMANDS[3], COMMANDS[4], zero_soft]
    assert doc['max_position_difference'] < 1e-12 and doc['max_heading_difference'] < 1e-12
    # The text form gives the same numbers.
    r = call('--forcing-from', tmp_path / 'between')
    assert r.returncode == 0 and 'largest difference from the logged poses' in r.stdout
    assert f'{doc["max_position_difference"]:.3g} m' in r.stdout


def test_a_late_recorder_replays_from_the_forcing_in_force(tmp_path):
    write_ticker_log(tmp_path / 'late', ARRIVALS, first_pose=30, first_applied=100)
    doc = replay_json(tmp_path / 'late')
    # The forcing in force at tick 100 took effect during tick 90: known from there on.
    assert doc['poses_before_first_forcing'] == 90 - 30
    assert doc['applications'][0]['forcing'] == list(COMMANDS[1])
    assert doc['max_position_difference'] < 1e-12


def test_a_log_the_configuration_does_not_explain_shows_by_how_much(tmp_path):
    write_ticker_log(tmp_path / 'shifted', ARRIVALS, offset_m=2e-7, offset_from=250)
    doc = replay_json(tmp_path / 'shifted')
    assert doc['max_position_difference'] == pytest.approx(2e-7, rel=1e-6)
    assert doc['max_position_difference_at'] > doc['start_time'] + 249 * 0.015


def test_a_clock_going_back_replays_the_first_run(tmp_path):
    write_ticker_log(tmp_path / 'restart', ARRIVALS, restart_at=180)
    r = call('--forcing-from', tmp_path / 'restart', '--json')
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc['poses'] == 180 and doc['clock_went_back'] and 'goes back' in r.stderr
    assert doc['max_position_difference'] < 1e-12


def _log(tmp_path, name, *, config=True, topics=('/pose', '/forcing_applied'), poses=5):
    from rclpy.serialization import serialize_message
    w = logio.LogWriter(tmp_path / name)
    if config:
        w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'source': 'test'})
    for topic in topics:
        type_name = {'/pose': 'geometry_msgs/msg/PoseStamped',
                     '/forcing': 'std_msgs/msg/Float64MultiArray',
                     '/forcing_applied': 'geometry_msgs/msg/Vector3Stamped'}[topic]
        ch = w.add_topic(topic, type_name)
        for i in range(poses if topic == '/pose' else 1 if topic == '/forcing_applied' else 0):
            t = (i + 1) * 10**8
            msg = (conv.pose_stamped_to_msg((0.0, 0.0, 0.0), t, 'odom') if topic == '/pose'
                   else conv.forcing_applied_to_msg(t, (0.0, 0.0, 9.5e-6), 'odom'))
            w.write(ch, serialize_message(msg), t)
    w.close()
    return tmp_path / name


def test_bad_logs_and_flags_give_one_line_and_status_2(tmp_path):
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'\x89MCAP0\r\n' + bytes(range(256)) * 4)
    bad_config = tmp_path / 'bad_config'
    w = logio.LogWriter(bad_config)
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'radius1_m': -1.0})
    w.close()
    cases = [
        ([tmp_path / 'missing'], 'no such file'),
        ([empty], 'empty'),
        ([garbage], 'log'),
        ([_log(tmp_path, 'no_config', config=False)], 'no configuration'),
        ([_log(tmp_path, 'no_pose', topics=('/forcing_applied',))], 'no /pose'),
        ([_log(tmp_path, 'old', topics=('/pose', '/forcing'))], 'predates'),
        ([_log(tmp_path, 'one_pose', poses=1)], 'nothing to compare'),
        ([bad_config], 'radius1_m'),
        ([_log(tmp_path, 'ok'), '--a', '3'], '--a cannot be combined'),
    ]
    for args, words in cases:
        r = call('--forcing-from', *args)
        err = r.stderr.strip()
        assert r.returncode == 2, (args, r.stdout, err)
        assert words in err and '\n' not in err and 'Traceback' not in err, (args, err)
        assert err.startswith('bd-sim: error:'), err


def test_the_replay_runs_without_ros(tmp_path):
    write_ticker_log(tmp_path / 'log', ARRIVALS)
    r = ros_free.run(tmp_path, 'bd-sim', '--forcing-from', str(tmp_path / 'log'), '--json')
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['max_position_difference'] < 1e-12
