"""The live view as the Foxglove app sees it: a WebSocket client connects, reads the server's
capabilities, subscribes, decodes what it receives and compares it with the simulation.

The client (:mod:`foxglove_client`) speaks the Foxglove WebSocket protocol with the
``websockets`` package and decodes protobuf with the schemas the server advertises, as the app
does. In-process tests drive :class:`bd_ros.view.foxglove_server.FoxgloveView` with the dynamics
node's own tick; node tests run ``dynamics_node``, ``replay_node`` and ``bd-sim`` as processes
(real DDS on a leased ``ROS_DOMAIN_ID``) and compare the view with the node's ``pose`` topics.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bd_ros import config
from bd_ros.core.model.angles import yaw_from_quaternion
from bd_ros.core.world.simulator import Simulator
from bd_ros.core.world.ticker import DynamicsTicker
from bd_ros.view.foxglove_server import (SCENE_TOPIC, STATE_TOPIC, TF_TOPIC, FoxgloveView,
                                         ViewError)
from bd_ros.view.scene import RobotLook, SceneState, Snapshot, Trails, looks_of, snapshot_of
from foxglove_client import FoxgloveClient
from ros_helpers import (Proc, RosClient, console_script, fake_position, record_fake_run,
                         ros_env, wait_for, wait_for_output)

REPO = Path(__file__).resolve().parent.parent
TOPICS = (SCENE_TOPIC, TF_TOPIC, STATE_TOPIC)
#: Capabilities that would let a client command the simulation: never advertised.
COMMANDING = {'clientPublish', 'services', 'parameters', 'parametersSubscribe', 'assets'}
FORCING = (100.0, 40.0, 9.5e-6)
FAST = {'excess_mass_kg': 8e-11, 'forcing_a_m_s2': FORCING[0], 'forcing_b_m_s2': FORCING[1]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def planar(tf) -> tuple[int, float, float, float]:
    """``(stamp_ns, x, y, yaw)`` of a decoded ``foxglove.FrameTransform``."""
    q = tf.rotation
    return (tf.timestamp.seconds * 1_000_000_000 + tf.timestamp.nanos, tf.translation.x,
            tf.translation.y, yaw_from_quaternion(q.x, q.y, q.z, q.w))


def transforms(got, child: str) -> list[tuple[int, float, float, float]]:
    return [planar(t) for topic, _, m in got if topic == TF_TOPIC for t in m.transforms
            if t.child_frame_id == child]


def entities(got, entity_id: str) -> list:
    return [e for topic, _, m in got if topic == SCENE_TOPIC for e in m.entities
            if e.id == entity_id]


def connect(port: int) -> FoxgloveClient:
    c = FoxgloveClient(port, timeout=20.0)
    c.wait_channels(TOPICS, timeout=20.0)
    assert c.subprotocol is not None
    caps = set(c.server_info['capabilities'])
    assert not caps & COMMANDING, caps
    c.subscribe(TOPICS)
    return c


# --------------------------------------------------------------------------- ROS-free parts

@pytest.mark.timeout(60)
def test_the_view_modules_import_without_ros_or_the_sdk():
    code = ('import sys; import bd_ros.view, bd_ros.view.scene, bd_ros.view.foxglove_server, '
            'bd_ros.view.picture; '
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "foxglove") '
            'or m.endswith("_msgs")]; print(bad); sys.exit(1 if bad else 0)')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       timeout=50, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.timeout(10)
def test_trails_span_the_whole_run_evenly_in_bounded_memory():
    trails = Trails(2, capacity=16)
    for k in range(1000):
        trails.add(np.array([[k, 0.0], [0.0, -k]], dtype=float))
        assert len(trails) <= 16
    pts = trails.points
    assert len(pts) >= 8
    x = pts[:, 0, 0]
    assert x[0] == 0.0 and x[-1] > 900         # from the start to (nearly) now
    steps = np.diff(x)
    assert np.all(steps == steps[0])            # evenly spaced in time
    np.testing.assert_array_equal(pts[:, 1, 1], -x)
    trails.clear()
    assert len(trails) == 0


@pytest.mark.timeout(10)
def test_bad_input_gives_a_clear_error_and_changes_nothing():
    look = RobotLook('r1', 'r1/base_link', 26e-6, 14e-6, 1.5e-3)
    with pytest.raises(ValueError, match='radius1_m must be a finite number > 0'):
        RobotLook('r1', 'r1/base_link', -1.0, 14e-6, 1.5e-3)
    with pytest.raises(ValueError, match="'r1' appears twice"):
        SceneState([look, look])
    with pytest.raises(ValueError, match='third_key'):
        SceneState([look], third_key='spring')
    state = SceneState([look])
    good = Snapshot(1, np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1),
                    (1.0, 2.0, 3e-6))
    state.update(good)
    with pytest.raises(ValueError, match=r'poses: expected shape \(1, 3\)'):
        state.update(Snapshot(2, np.zeros((2, 3)), np.zeros((1, 2)), np.zeros((1, 2)),
                              np.zeros(1), (1.0, 2.0, 3e-6)))
    assert state.latest is good and len(state.trails) == 1
    with pytest.raises(ValueError, match='robot index'):
        state.set_goal(1, 0.0, 0.0)
    with pytest.raises(ValueError, match='must be finite'):
        state.set_goal(0, math.nan, 0.0)
    assert dict(state.goals) == {}
    with pytest.raises(ViewError, match='port'):
        FoxgloveView([look], port=70000)
    with pytest.raises(ViewError, match='host'):
        FoxgloveView([look], port=0, host='')
    with pytest.raises(ValueError, match='rate_hz'):
        FoxgloveView([look], port=0, rate_hz=0.0)


@pytest.mark.timeout(20)
def test_a_missing_sdk_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, 'foxglove', None)      # "import foxglove" now fails
    look = RobotLook('r1', 'base_link', 26e-6, 14e-6, 1.5e-3)
    with pytest.raises(ViewError, match=r'bd_ros\[view\]'):
        FoxgloveView([look], port=0)


@pytest.mark.timeout(20)
def test_a_port_in_use_is_refused_with_the_address():
    look = RobotLook('r1', 'base_link', 26e-6, 14e-6, 1.5e-3)
    with FoxgloveView([look], port=0) as first:
        with pytest.raises(ViewError, match=f'127.0.0.1:{first.port}'):
            FoxgloveView([look], port=first.port)


@pytest.mark.timeout(60)
def test_the_view_of_a_cell_stepped_as_the_node_ticks_matches_the_cell():
    """The cell of config/cell.yaml stepped by the dynamics node's tick (as bd-sim does): every
    frame the client decodes is the cell at that frame's stamp, spheres, frames and series."""
    values = config.load_params_file(str(REPO / 'config' / 'cell.yaml'))
    ticker = DynamicsTicker(values)
    names = ticker.sim.names
    with FoxgloveView(looks_of(ticker.sim), port=0, rate_hz=1000.0) as view:
        with connect(view.port) as client:
            wait_for(lambda: view._tf.has_sinks() and view._scene.has_sinks(), 10,
                     what='the client subscribed')
            view.set_goal(2, 6.3e-3, 3e-4)
            truth = {}
            for k in range(1, 41):
                t_ns = k * 500_000_000              # 0.5 s of simulated time a frame
                ticker.tick(t_ns)
                truth[ticker.state_ns] = snapshot_of(ticker.sim, ticker.state_ns)
                view.show(truth[ticker.state_ns])
            got = client.receive(lambda g: sum(t == TF_TOPIC for t, _, _ in g) >= 40)
    for i, name in enumerate(names):
        frames = transforms(got, f'{name}/base_link')
        assert len(frames) == 40
        for stamp, x, y, yaw in frames:
            pose = truth[stamp].poses[i]
            assert (x, y) == pytest.approx(tuple(pose[:2]), abs=1e-15)
            assert math.remainder(yaw - pose[2], 2 * math.pi) == pytest.approx(0, abs=1e-12)
        dumbbells = entities(got, name)
        assert dumbbells
        for e in dumbbells:
            # In the robot's own frame, locked to it: at the frame's pose, the spheres are the
            # cell's, to scale.
            assert e.frame_id == f'{name}/base_link' and e.frame_locked
            stamp = e.timestamp.seconds * 1_000_000_000 + e.timestamp.nanos
            snap, look = truth[stamp], view.state.looks[i]
            x, y, yaw = snap.poses[i]
            for sphere, centre, radius in ((e.spheres[0], snap.sphere1[i], look.radius1_m),
                                           (e.spheres[1], snap.sphere2[i], look.radius2_m)):
                p = sphere.pose.position
                world = (x + p.x * math.cos(yaw) - p.y * math.sin(yaw),
                         y + p.x * math.sin(yaw) + p.y * math.cos(yaw))
                assert world == pytest.approx(tuple(centre), abs=1e-12)
                assert sphere.size.x == pytest.approx(2 * radius)
        assert entities(got, f'{name}/trail'), 'no trail'
    goal = entities(got, 'rod/goal')
    assert goal and not entities(got, 'soft/goal')
    pts = goal[-1].lines[0].points
    assert np.mean([p.x for p in pts]) == pytest.approx(6.3e-3)
    assert np.mean([p.y for p in pts]) == pytest.approx(3e-4)
    series = [m for t, _, m in got if t == STATE_TOPIC]
    assert series
    for s in series:
        assert (s['a_m_s2'], s['b_m_s2'], s['stiffness_n_m']) == (200.0, 80.0, 9.5e-06)
        snap = truth[s['timestamp']['sec'] * 1_000_000_000 + s['timestamp']['nsec']]
        for i, r in enumerate(s['robots']):
            assert r['name'] == names[i]
            assert r['heading_rad'] == pytest.approx(snap.poses[i, 2], abs=1e-12)
            assert r['speed_m_s'] == pytest.approx(snap.speeds[i], rel=1e-12)
    ellipse = entities(got, 'forcing')[-1]
    assert 'a = 200 m/s^2, b = 80 m/s^2' in ellipse.texts[0].text


@pytest.mark.timeout(30)
def test_the_throttle_shows_at_most_rate_hz_frames():
    values = config.defaults(config.DYNAMICS_PARAMS)
    sim = Simulator(config.robot_from_values(values), forcing=FORCING)
    with FoxgloveView(looks_of(sim), port=0, rate_hz=20.0) as view:
        shown = sum(view.feed(sim, k + 1, wall_ns=k * 1_000_000) for k in range(1000))
    assert shown == 20          # one second of 1 kHz feeds at 20 Hz


@pytest.mark.timeout(60)
def test_the_picture_is_drawn_from_the_same_scene(tmp_path):
    from bd_ros.view.picture import run_and_draw
    values = config.load_params_file(str(REPO / 'config' / 'cell.yaml'))
    path = run_and_draw(values, 60.0, str(tmp_path / 'view.png'), frames=20,
                        goals={0: (1e-4, 1e-4)})
    data = Path(path).read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000


# --------------------------------------------------------------------------- real processes

class PoseClient(RosClient):
    """The test's node (:class:`ros_helpers.RosClient`) recording ``PoseStamped`` topics and
    publishing goals."""

    def __init__(self, domain_id: int, topics):
        from geometry_msgs.msg import PoseStamped
        super().__init__(domain_id, 'view_test_client')
        self.poses: dict[str, dict[int, tuple[float, float, float]]] = {t: {} for t in topics}
        with self.lock:
            for topic in topics:
                self.node.create_subscription(PoseStamped, topic,
                                              lambda m, t=topic: self._on_pose(t, m), 100)

    def _on_pose(self, topic, m):
        q = m.pose.orientation
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        self.poses[topic][stamp] = (m.pose.position.x, m.pose.position.y,
                                    yaw_from_quaternion(q.x, q.y, q.z, q.w))

    def goal(self, topic: str, x: float, y: float) -> None:
        from geometry_msgs.msg import PoseStamped
        msg = PoseStamped()
        msg.header.frame_id = 'odom'
        msg.pose.position.x, msg.pose.position.y = x, y
        msg.pose.orientation.w = 1.0
        self.pub(topic, msg, wait_subscriber=False)


_exe = console_script


def _node_args(params: dict, ns: str) -> list[str]:
    args = [_exe('dynamics_node'), '--ros-args', '-r', f'__ns:={ns}']
    for k, v in params.items():
        args += ['-p', f'{k}:={v!r}' if isinstance(v, float) else f'{k}:={v}']
    return args


def assert_matches_pose_topic(frames, published) -> None:
    """Every view frame is the pose the node published with the same stamp."""
    matched = [(f, published[f[0]]) for f in frames if f[0] in published]
    assert len(matched) >= 5, f'{len(matched)} of {len(frames)} frames matched a pose stamp'
    for (_, x, y, yaw), (px, py, pyaw) in matched:
        assert (x, y) == pytest.approx((px, py), abs=1e-15)
        assert math.remainder(yaw - pyaw, 2 * math.pi) == pytest.approx(0, abs=1e-9)


@pytest.mark.timeout(90)
def test_the_dynamics_node_view_shows_the_poses_it_publishes(domain):
    port = free_port()
    client = PoseClient(domain, ['/v/pose'])
    try:
        with Proc(_node_args({**FAST, 'foxglove_port': port}, '/v'), env=ros_env(domain)) as p:
            wait_for_output(p, f'live view on ws://127.0.0.1:{port}', timeout=30)
            with connect(port) as fox:
                assert fox.server_info['name'] == '/v/dynamics_node'
                wait_for(lambda: len(client.poses['/v/pose']) > 10, 20, what='poses')
                got = fox.receive(lambda g: len(transforms(g, 'base_link')) >= 15, timeout=20)
                client.goal('/v/goal_pose', 2e-5, -1e-5)
                got += fox.receive(lambda g: entities(g, 'dynamics_node/goal'), timeout=20)
            p.send_signal(signal.SIGINT)
            assert p.wait(10) == 0, p.describe()
        assert_matches_pose_topic(transforms(got, 'base_link'), client.poses['/v/pose'])
        goal = entities(got, 'dynamics_node/goal')[-1].lines[0].points
        assert np.mean([q.x for q in goal]) == pytest.approx(2e-5)
        assert entities(got, 'dynamics_node') and entities(got, 'forcing')
    finally:
        client.close()


@pytest.mark.timeout(90)
def test_a_cell_node_view_has_a_frame_per_robot_at_its_pose(domain):
    port = free_port()
    names = ('soft', 'stiff', 'rod')
    client = PoseClient(domain, [f'/c/{n}/pose' for n in names])
    args = _node_args({'foxglove_port': port}, '/c')
    args += ['--params-file', str(REPO / 'config' / 'cell.yaml')]
    try:
        with Proc(args, env=ros_env(domain)) as p:
            wait_for_output(p, 'live view on', timeout=30)
            with connect(port) as fox:
                wait_for(lambda: all(len(v) > 10 for v in client.poses.values()), 20,
                         what='poses of every robot')
                got = fox.receive(lambda g: len(transforms(g, 'rod/base_link')) >= 15,
                                  timeout=20)
                client.goal('/c/stiff/goal_pose', 3.1e-3, 1e-4)
                got += fox.receive(lambda g: entities(g, 'stiff/goal'), timeout=20)
            p.send_signal(signal.SIGINT)
            assert p.wait(10) == 0, p.describe()
        for n in names:
            assert_matches_pose_topic(transforms(got, f'{n}/base_link'),
                                      client.poses[f'/c/{n}/pose'])
        series = [m for t, _, m in got if t == STATE_TOPIC]
        assert [r['name'] for r in series[-1]['robots']] == list(names)
    finally:
        client.close()


@pytest.mark.timeout(60)
def test_a_node_without_the_sdk_refuses_to_start_naming_the_extra(domain, tmp_path):
    shadow = tmp_path / 'foxglove'
    shadow.mkdir()
    (shadow / '__init__.py').write_text('raise ImportError("no foxglove here")\n')
    env = ros_env(domain)
    env['PYTHONPATH'] = os.pathsep.join([str(tmp_path), env['PYTHONPATH']])
    with Proc(_node_args({'foxglove_port': free_port()}, '/nosdk'), env=env) as p:
        assert p.wait(30) == 2, p.describe()
        assert 'bd_ros[view]' in p.stderr
    with Proc(_node_args({'foxglove_port': 70000}, '/badport'), env=ros_env(domain)) as p:
        assert p.wait(30) == 2, p.describe()
        assert 'foxglove_port' in p.stderr


@pytest.mark.timeout(90)
def test_bd_sim_plays_the_run_to_the_view_then_summarises():
    port = free_port()
    args = [_exe('bd-sim'), '--a', '100', '--b', '40', '--duration', '40', '--view-speed', '10',
            '--foxglove-port', str(port), '--json']
    with Proc(args, env=dict(os.environ, PYTHONUNBUFFERED='1')) as p:
        wait_for_output(p, f'live view on ws://127.0.0.1:{port}', timeout=30)
        with connect(port) as fox:
            got = fox.receive(lambda g: len(transforms(g, 'base_link')) >= 10, timeout=20)
        assert p.wait(30) == 0, p.describe()
        summary = json.loads(p.stdout)
    values = config.defaults(config.DYNAMICS_PARAMS)
    for stamp, x, y, yaw in transforms(got, 'base_link'):
        # The node's tick is exact for the averaged model: the core at the same time.
        sim = Simulator(config.robot_from_values(values), forcing=(100.0, 40.0, None))
        sim.advance((stamp - 1) / 1e9)
        assert (x, y) == pytest.approx(sim.pose[:2], abs=1e-13)
        assert 0 < stamp <= 40e9 + 1
    assert summary['end_time'] == 40.0


@pytest.mark.timeout(120)
def test_the_replay_node_view_shows_the_logged_poses(domain, tmp_path):
    log = tmp_path / 'run'
    record_fake_run(domain, log, count=150, rate_hz=50.0)
    port = free_port()
    args = [sys.executable, '-m', 'bd_ros.nodes.replay_node', str(log), '--foxglove-port',
            str(port), '--quiet']
    with Proc(args, env=ros_env(domain)) as p:
        wait_for_output(p, 'live view on', timeout=30)
        with connect(port) as fox:
            got = fox.receive(lambda g: len(transforms(g, 'base_link')) >= 10, timeout=20)
        assert p.wait(30) == 0, p.describe()
    assert 'the view draws the default robot' in p.stderr     # the fake log has no config
    from ros_helpers import FAKE_T0_S
    for stamp, x, y, _ in transforms(got, 'base_link'):
        fx, fy = fake_position(stamp / 1e9 - FAKE_T0_S)
        assert (x, y) == pytest.approx((fx, fy), abs=1e-12)
