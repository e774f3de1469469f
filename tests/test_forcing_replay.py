"""``bd-sim --forcing-from <log>``: deterministic replay of a recorded run (issue 5, "Replay").

The acceptance test records a live run (the ``dynamics_node`` process owning ``/clock`` at a high
``real_time_factor``, ``recorder_node``, and this process publishing forcing commands on real DDS)
and re-simulates it with the installed ``bd-sim``: the averaged model, the logged configuration
and the logged ticks reproduce every logged pose to under 1e-9 m.

Logs written here in-process with the node's own tick logic
(:class:`~bd_ros.nodes.dynamics_node.DynamicsTicker`) check what a live run cannot control: a
command arriving between ticks (its time is not in the log and is fitted), rejected commands,
a log that does not match its configuration, and every kind of bad input.
"""
from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

import ros_helpers as rh  # noqa: E402
from bd_ros import conversions as conv  # noqa: E402
from bd_ros import logio  # noqa: E402
from bd_ros.config import DYNAMICS_PARAMS, validate_values  # noqa: E402

BD_SIM = Path(sys.executable).parent / 'bd-sim'
#: A fast robot (10x the default excess mass): at (100, 40) m/s^2 a few um/s, so a command
#: applied one tick late moves the poses by ~1e-8 m, far above the 1e-9 m of the claim.
FAST = {'excess_mass_kg': 8e-11}
#: What the test publisher commands: [a, b, stiffness]; the third is above max_amplitude_m_s2
#: (500) and is rejected by the node, and so by the replay.
COMMANDS = [(100.0, 40.0, 9.5e-6), (-80.0, 60.0, 9.5e-6), (900.0, 0.0, 9.5e-6),
            (50.0, -100.0, 2e-5), (120.0, 0.0, 4e-6)]
REJECTED = {2}


def bd_sim(*args) -> subprocess.CompletedProcess:
    assert BD_SIM.exists(), f'console script {BD_SIM} is not installed (pip install -e .)'
    return subprocess.run([str(BD_SIM), *map(str, args)], capture_output=True, text=True,
                          timeout=120, env=rh.ros_env(0), cwd=str(rh.REPO_ROOT))


call = rh.bd_sim_in_process


def replay_json(log, run=call) -> dict:
    r = run('--forcing-from', log, '--json')
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


# --------------------------------------------------------------------------- the live run

def _publisher(domain_id: int):
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('test_forcing_publisher', context=context)
    return context, node, node.create_publisher(Float64MultiArray, 'forcing', 10)


def test_replay_of_a_live_run_matches_the_logged_poses(tmp_path):
    params = tmp_path / 'robot.yaml'
    params.write_text(yaml.safe_dump({'dynamics_node': {'ros__parameters': dict(
        FAST, model='averaged', update_rate_hz=20.0, publish_clock=True,
        real_time_factor=50.0, diagnostics_rate_hz=1.0)}}))
    out = tmp_path / 'run'
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    with rh.domain_id_lease() as domain:
        env = rh.ros_env(domain)
        rec_args = rh.python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p',
                                    f'output:={out}', '-p', 'topics:=[forcing, pose, /clock]')
        with rh.Proc(rec_args, env=env) as rec, \
                rh.Proc([exe, '--ros-args', '--params-file', str(params)], env=env) as dyn:
            context, node, pub = _publisher(domain)
            try:
                for what in ('recording /pose', 'recording /clock', 'recording /forcing',
                             'stored the parameters of /dynamics_node'):
                    rh.wait_for_output(rec, what, timeout=20)
                rh.wait_for(lambda: pub.get_subscription_count() >= 2, timeout=10,
                            what='the node and the recorder subscribed to forcing')
                from std_msgs.msg import Float64MultiArray
                for forcing in COMMANDS:
                    time.sleep(0.25)     # ~12 s of simulated motion between commands
                    pub.publish(Float64MultiArray(data=list(forcing)))
                time.sleep(0.25)
            finally:
                node.destroy_node()
                context.try_shutdown()
            rec.send_signal(signal.SIGINT)
            assert rec.wait(timeout=15) == 0, rec.describe()
            dyn.send_signal(signal.SIGINT)
            assert dyn.wait(timeout=10) == 0, dyn.describe()
    assert 'rejected forcing command' in dyn.stderr

    doc = replay_json(out, run=bd_sim)       # the installed console script
    counts = logio.LogReader(out).counts()
    assert counts['/forcing'] == len(COMMANDS)
    assert doc['model'] == 'averaged' and doc['poses'] == counts['/pose'] > 100
    assert doc['config_source'] == 'query:/dynamics_node'
    assert doc['commands']['rejected'] == len(REJECTED)
    assert doc['commands']['applied'] == len(COMMANDS) - len(REJECTED)
    # The node owns /clock: it applied the commands at clock times the log holds (unless the
    # recorder missed that /clock message: then the time is fitted, and exact all the same).
    assert doc['commands']['at_logged_time'] + doc['commands']['fitted_between_ticks'] == \
        len(COMMANDS) - len(REJECTED)
    hows = [a['how'] for a in doc['applications']]
    assert all((h == 'rejected') == (i in REJECTED) for i, h in enumerate(hows)), hows
    assert doc['end_time'] - doc['start_time'] > 40.0          # simulated seconds
    assert doc['max_position_difference'] < 1e-9, doc
    assert doc['max_heading_difference'] < 1e-9, doc


# --------------------------------------------------------------------------- logs made here

def write_ticker_log(path, arrivals, n_ticks=300, tick_ns=20_000_000, seed=3, offset_m=0.0,
                     offset_from=150, **params) -> dict:
    """A log like the recorder's of a dynamics node on a continuous clock, written with the
    node's tick logic: ``arrivals`` maps a tick index to ``(forcing, fraction)``, the command
    arriving ``fraction`` of the way through that tick's interval (0: at the previous tick).
    ``offset_m`` shifts the logged x of the poses from tick ``offset_from`` on (a log that the
    configuration does not explain)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray

    from bd_ros.nodes.dynamics_node import DynamicsTicker
    rng = random.Random(seed)
    values = validate_values(DYNAMICS_PARAMS, dict(FAST, **params))
    ticker = DynamicsTicker(values)
    w = logio.LogWriter(path)
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'source': 'test', **values})
    pose_ch = w.add_topic('/pose', 'geometry_msgs/msg/PoseStamped')
    forcing_ch = w.add_topic('/forcing', 'std_msgs/msg/Float64MultiArray')
    prev = now = 7 * 10**9
    ticker.tick(now)
    for i in range(1, n_ticks):
        now = prev + tick_ns + rng.randint(-tick_ns // 4, tick_ns // 4)
        if i in arrivals:
            forcing, fraction = arrivals[i]
            t = prev + int(fraction * (now - prev))
            try:
                ticker.command_forcing(forcing, t)
            except ValueError:
                pass                    # rejected, as the node does
            w.write(forcing_ch, serialize_message(Float64MultiArray(data=list(forcing))),
                    t + 150_000)        # the recorder receives it a little later
        ticker.tick(now)
        x, y, h = ticker.sim.pose
        if i >= offset_from:
            x += offset_m
        msg = conv.pose_stamped_to_msg((x, y, h), conv.stamp_to_msg(ticker.state_ns), 'odom')
        w.write(pose_ch, serialize_message(msg), now + 400_000, ticker.state_ns)
        prev = now
    w.close()
    return values


ARRIVALS_AT_TICKS = {20: (COMMANDS[0], 0.0), 90: (COMMANDS[1], 0.0), 150: (COMMANDS[2], 0.0),
                     200: (COMMANDS[3], 0.0)}


def test_commands_between_ticks_are_fitted_and_said_so(tmp_path):
    arrivals = {20: (COMMANDS[0], 0.37), 90: (COMMANDS[1], 0.81), 150: (COMMANDS[2], 0.5),
                200: (COMMANDS[3], 0.05)}
    write_ticker_log(tmp_path / 'between', arrivals)
    r = call('--forcing-from', tmp_path / 'between', '--json')
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [a['how'] for a in doc['applications']] == ['fitted', 'fitted', 'rejected', 'fitted']
    assert 'fitted' in r.stderr and '\n' not in r.stderr.strip()
    assert doc['max_position_difference'] < 1e-9, doc
    # Commands in consecutive ticks: each one's effect is soon mixed with the next one's.
    arrivals = {40 + i: (COMMANDS[j], f) for i, (j, f) in enumerate(
        [(0, 0.3), (1, 0.6), (3, 0.9), (4, 0.1)])}
    write_ticker_log(tmp_path / 'consecutive', arrivals)
    doc = replay_json(tmp_path / 'consecutive')
    assert doc['commands']['fitted_between_ticks'] == 4
    assert doc['max_position_difference'] < 1e-9, doc


def test_commands_at_ticks_replay_exactly_and_a_wrong_log_shows(tmp_path):
    write_ticker_log(tmp_path / 'ticks', ARRIVALS_AT_TICKS)
    doc = replay_json(tmp_path / 'ticks')
    assert [a['how'] for a in doc['applications']] == ['tick', 'tick', 'rejected', 'tick']
    assert doc['commands'] == {'logged': 4, 'applied': 3, 'rejected': 1, 'at_logged_time': 3,
                               'fitted_between_ticks': 0, 'not_identified': 0}
    assert doc['max_position_difference'] < 1e-12 and doc['max_heading_difference'] < 1e-12
    assert doc['log_departs_at'] is None
    # Poses the configuration does not produce: the difference says by how much ...
    write_ticker_log(tmp_path / 'shifted', ARRIVALS_AT_TICKS, offset_m=2e-7, offset_from=250)
    doc = replay_json(tmp_path / 'shifted')
    assert doc['max_position_difference'] == pytest.approx(2e-7, rel=1e-6)
    # ... and the time of a command after they part is not made up, but said to be unknown.
    write_ticker_log(tmp_path / 'parted', ARRIVALS_AT_TICKS, offset_m=2e-7, offset_from=150)
    r = call('--forcing-from', tmp_path / 'parted', '--json')
    doc = json.loads(r.stdout)
    assert [a['how'] for a in doc['applications']] == ['tick', 'tick', 'rejected', 'unmatched']
    assert doc['log_departs_at'] is not None and 'depart' in r.stderr
    assert doc['max_position_difference'] >= 2e-7 * (1 - 1e-6)
    # The text form gives the same numbers.
    r = call('--forcing-from', tmp_path / 'ticks')
    assert r.returncode == 0 and 'largest difference from the logged poses' in r.stdout
    assert 'rejected: forcing a = 900' in r.stdout


def test_the_forcing_timeout_is_replayed(tmp_path):
    write_ticker_log(tmp_path / 'timeout', ARRIVALS_AT_TICKS, forcing_timeout_s=0.5)
    doc = replay_json(tmp_path / 'timeout')
    assert doc['max_position_difference'] < 1e-12, doc


def _log_without(tmp_path, name, *, config=True, topics=('/pose', '/forcing'), poses=5):
    from rclpy.serialization import serialize_message
    w = logio.LogWriter(tmp_path / name)
    if config:
        w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'source': 'test'})
    for topic in topics:
        type_name = ('geometry_msgs/msg/PoseStamped' if topic == '/pose'
                     else 'std_msgs/msg/Float64MultiArray')
        ch = w.add_topic(topic, type_name)
        if topic == '/pose':
            for i in range(poses):
                t = (i + 1) * 10**8
                w.write(ch, serialize_message(conv.pose_stamped_to_msg((0.0, 0.0, 0.0),
                                                                conv.stamp_to_msg(t), 'odom')), t)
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
        ([_log_without(tmp_path, 'no_config', config=False)], 'no configuration'),
        ([_log_without(tmp_path, 'no_pose', topics=('/forcing',))], 'no /pose'),
        ([_log_without(tmp_path, 'no_forcing', topics=('/pose',))], 'no /forcing'),
        ([_log_without(tmp_path, 'one_pose', poses=1)], 'nothing to compare'),
        ([bad_config], 'radius1_m'),
        ([_log_without(tmp_path, 'ok'), '--a', '3'], '--a cannot be combined'),
    ]
    for args, words in cases:
        r = call('--forcing-from', *args)
        err = r.stderr.strip()
        assert r.returncode == 2, (args, r.stdout, err)
        assert words in err and '\n' not in err and 'Traceback' not in err, (args, err)
        assert err.startswith('bd-sim: error:'), err
