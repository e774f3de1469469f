"""Helpers for tests that run ROS nodes as real processes on real DDS over loopback.

* :func:`domain_id_lease` hands out a ``ROS_DOMAIN_ID`` in 0..101 that no other test process on
  this machine holds (a file lock per id), so parallel test runs never see each other.
* :func:`ros_env` is the environment for a child process: that domain, localhost-only discovery,
  the repository on ``PYTHONPATH`` and the venv on ``AMENT_PREFIX_PATH``.
* :func:`wait_for` polls a condition with a timeout (tests never sleep a fixed time).
* :class:`Proc` runs a child with its output in files (a full pipe never blocks it).
* :class:`RosClient` is the test's own node in the pytest process (its own rclpy context, spun
  by a thread): it records topics, publishes, calls services; the node-test files' clients
  are it or subclasses of it.
* :func:`console_script` is the path of an installed console script (``dynamics_node``...).

Run as a script, ``python tests/ros_helpers.py fake-system ...`` plays the topics of the dynamics
node and the heading controller with deterministic content (see :func:`fake_message`), so the
recorder, replay and report can be tested without the real nodes.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Iterator, Sequence

REPO_ROOT = Path(__file__).resolve().parent.parent
_LOCK_DIR = Path(tempfile.gettempdir()) / 'bd_ros_test_domains'


@contextlib.contextmanager
def domain_id_lease() -> Iterator[int]:
    """Hold a ``ROS_DOMAIN_ID`` (0..101) that no other process using this helper holds."""
    _LOCK_DIR.mkdir(exist_ok=True)
    ids = list(range(0, 102))
    random.shuffle(ids)
    for domain_id in ids:
        f = open(_LOCK_DIR / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        try:
            yield domain_id
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        return
    raise RuntimeError('all ROS domain ids 0..101 are taken by other test processes')


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a ROS child process on ``domain_id``, loopback discovery only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['PYTHONUNBUFFERED'] = '1'
    # A crash (SIGSEGV) or SIGABRT prints the Python stack of every thread on stderr.
    env['PYTHONFAULTHANDLER'] = '1'
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env.update(extra)
    return env


def wait_for(predicate: Callable[[], object], timeout: float = 10.0, interval: float = 0.02,
             what: str = 'condition'):
    """Poll ``predicate`` until it returns a true value (returned) or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(interval)


def send_until(send: Callable[[], None], taken: Callable[[], object], timeout: float,
               resend_s: float, what: str = 'condition'):
    """Call ``send()`` every ``resend_s`` until ``taken()`` returns a true value (returned)
    or ``timeout`` s pass (``AssertionError``): a message published just after its publisher
    matched the subscription can be lost, so idempotent messages are sent again."""
    deadline = time.monotonic() + timeout
    while True:
        send()
        try:
            return wait_for(taken, min(resend_s, max(deadline - time.monotonic(), 0.0)),
                            what=what)
        except AssertionError:
            if time.monotonic() >= deadline:
                raise


def main_in_process(main: Callable, prog: str, *args) -> subprocess.CompletedProcess:
    """Run a console script's ``main`` (``sys.exit(main())``) in this process: no interpreter
    start-up and imports, a second or more per run on a loaded machine. argparse's exits
    arrive as ``SystemExit``; the output is captured."""
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
    return subprocess.CompletedProcess([prog, *args], code, out.getvalue(), err.getvalue())


def bd_sim_in_process(*args) -> subprocess.CompletedProcess:
    """Run ``bd-sim``'s ``main`` in this process (:func:`main_in_process`)."""
    from bd_ros.cli.sim import main
    return main_in_process(main, 'bd-sim', *args)


def harmonic_trend(t, values, omega: float):
    """``[mean, slope]`` rows of ``values`` (shape (m, k)) at times ``t`` [s]: least squares
    about the window centre, with the first two harmonics of ``omega`` [rad/s] (the full
    model's wobble) fitted out when the sample phases spread over its period (they do unless
    the samples come in step with it)."""
    import numpy as np
    t = np.asarray(t, dtype=float)
    tt = t - 0.5 * (t[0] + t[-1])
    cols = [np.ones_like(tt), tt]
    if len(t) >= 10:
        for j in (1, 2):
            ph = np.exp(1j * j * omega * t)
            if abs(ph.mean()) < 0.7:
                cols += [ph.real, ph.imag]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), values, rcond=None)
    return coef[:2]


def call_service(node, srv_type, name: str, request, timeout: float = 10.0,
                 resend_after: float = 2.0, lock=None):
    """Call service ``name`` from ``node`` (spun by another thread) and return the response.

    Fast DDS drops a response when the server has not yet matched the client's response reader
    ("failed to send response (timeout): client will not receive response"), which happens on a
    loaded machine right after discovery although ``service_is_ready()`` is already true. So the
    request is sent again every ``resend_after`` s until ``timeout``: only for idempotent
    requests (reset, set or get parameters), which is all the tests call.
    """
    guard = lock if lock is not None else contextlib.nullcontext()
    with guard:
        cli = node.create_client(srv_type, name)
    try:
        deadline = time.monotonic() + timeout
        wait_for(cli.service_is_ready, timeout, what=f'service {name}')
        while True:
            fut = cli.call_async(request)
            end = min(deadline, time.monotonic() + resend_after)
            while not fut.done() and time.monotonic() < end:
                time.sleep(0.01)
            if fut.done():
                return fut.result()
            cli.remove_pending_request(fut)
            if time.monotonic() >= deadline:
                raise AssertionError(f'timed out after {timeout:g} s waiting for the response '
                                     f'of {name}')
    finally:
        with guard:
            node.destroy_client(cli)


def console_script(name: str) -> str:
    """The installed console script ``name`` (what ``ros2 run bd_ros <name>`` starts)."""
    import shutil
    exe = shutil.which(name) or str(Path(sys.executable).parent / name)
    assert Path(exe).exists(), f'{name} is not installed (pip install -e .)'
    return exe


class RosClient:
    """A node in the pytest process, in its own rclpy context on ``domain_id`` (loopback
    discovery), spun by a daemon thread from construction on.

    It records any topic (:meth:`sub`: ``(monotonic s, msg)`` in ``msgs[topic]``), publishes
    once the topic has a subscriber (:meth:`pub`), calls services and sets parameters with
    :func:`call_service`'s resends, and shuts its context down on :meth:`close`. Subclasses
    add their own subscriptions (``self.node.create_subscription``) and keep what they receive
    under ``self.lock``. ``wait_s``: the default wall timeout once the graph is up.
    """

    def __init__(self, domain_id: int, name: str = 'test_client', wait_s: float = 10.0):
        import collections

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        self._rclpy = rclpy
        self.wait_s = wait_s
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = collections.defaultdict(list)
        self._pubs: dict[str, object] = {}
        self._subs: dict[str, object] = {}
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        with contextlib.suppress(Exception):       # the context shuts down at close()
            self.executor.spin()

    # -- topics

    def sub(self, topic: str, cls, qos=100):
        """Record ``topic`` (once): ``(time.monotonic(), msg)`` appended to ``msgs[topic]``."""
        if topic in self._subs:
            return

        def cb(msg, topic=topic):
            self.msgs[topic].append((time.monotonic(), msg))
        with self.lock:
            self._subs[topic] = self.node.create_subscription(cls, topic, cb, qos)

    def publisher(self, topic: str, cls, qos=10):
        """The client's publisher on ``topic`` (created once)."""
        with self.lock:
            if topic not in self._pubs:
                self._pubs[topic] = self.node.create_publisher(cls, topic, qos)
            return self._pubs[topic]

    def pub(self, topic: str, msg, wait_subscriber: bool = True, timeout: float | None = None):
        """Publish ``msg`` on ``topic``, first waiting (``timeout``, default ``wait_s``) for a
        subscriber unless ``wait_subscriber`` is false."""
        p = self.publisher(topic, type(msg))
        if wait_subscriber:
            wait_for(lambda: p.get_subscription_count() > 0,
                     self.wait_s if timeout is None else timeout, what=f'subscriber on {topic}')
        p.publish(msg)

    def since(self, topic: str, t0: float) -> list:
        """The messages recorded on ``topic`` received at or after monotonic ``t0``."""
        return [m for t, m in list(self.msgs[topic]) if t >= t0]

    def latest(self, topic: str):
        return self.msgs[topic][-1][1] if self.msgs[topic] else None

    def wait_msgs(self, topic: str, n: int, t0: float = 0.0, timeout: float | None = None,
                  pred=None) -> list:
        """At least ``n`` messages on ``topic`` since ``t0`` (satisfying ``pred``)."""
        def enough():
            got = [m for m in self.since(topic, t0) if pred is None or pred(m)]
            return got if len(got) >= n else None
        return wait_for(enough, self.wait_s if timeout is None else timeout,
                        what=f'{n} messages on {topic}')

    # -- services

    def call(self, srv_type, name: str, request, timeout: float | None = None):
        return call_service(self.node, srv_type, name, request,
                            self.wait_s if timeout is None else timeout, lock=self.lock)

    def set_params(self, node_fqn: str, **params):
        """Set parameters through ``node_fqn``'s SetParameters service; the list of results."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in params.items()])
        return self.call(SetParameters, f'{node_fqn}/set_parameters', req).results

    def close(self):
        self._rclpy.try_shutdown(context=self.context)     # wakes the spinning thread
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) process ``pid`` has used [s]."""
    import psutil
    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


class Proc:
    """A child process whose stdout/stderr go to files; killed on exit of the ``with``."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None,
                 cwd: str | Path | None = None):
        self.args = [str(a) for a in args]
        self._out = tempfile.TemporaryFile()
        self._err = tempfile.TemporaryFile()
        self._final: dict[int, str] = {}
        self.popen = subprocess.Popen(self.args, env=env, cwd=str(cwd or REPO_ROOT),
                                      stdin=subprocess.DEVNULL, stdout=self._out,
                                      stderr=self._err)

    def _read(self, f) -> str:
        if f.closed:  # after the ``with``: what was captured then
            return self._final.get(id(f), '')
        f.flush()
        pos = f.tell()
        f.seek(0)
        text = f.read().decode('utf-8', 'replace')
        f.seek(pos)
        return text

    @property
    def stdout(self) -> str:
        return self._read(self._out)

    @property
    def stderr(self) -> str:
        return self._read(self._err)

    def send_signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def wait(self, timeout: float = 20.0) -> int:
        """Wait for exit; on timeout kill it and raise ``AssertionError`` with its output."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f'{self.args[:4]} did not exit within {timeout:g} s\n'
                                 f'stdout:\n{self.stdout}\nstderr:\n{self.stderr}') from None

    def wait_idle(self, quiet_s: float = 0.5, timeout: float = 15.0) -> None:
        """Wait until the process has used under a tenth of ``quiet_s`` of CPU time over
        ``quiet_s`` of wall time (a recorder has taken what its subscriptions had queued, on a
        machine of any load), or ``timeout`` has passed."""
        deadline = time.monotonic() + timeout
        last = cpu_seconds(self.popen.pid)
        while time.monotonic() < deadline and self.popen.poll() is None:
            time.sleep(quiet_s)
            now = cpu_seconds(self.popen.pid)
            if now - last < 0.1 * quiet_s:
                return
            last = now

    def describe(self) -> str:
        return f'rc={self.popen.returncode}\nstdout:\n{self.stdout}\nstderr:\n{self.stderr}'

    def __enter__(self) -> 'Proc':
        return self

    def __exit__(self, *exc) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()
        self._final = {id(self._out): self.stdout, id(self._err): self.stderr}
        self._out.close()
        self._err.close()


def python_module(module: str, *args: str) -> list[str]:
    """Command line running ``module`` with this interpreter (no install needed)."""
    return [sys.executable, '-m', module, *args]


def helper_command(*args: str) -> list[str]:
    """Command line running this file as a script (``fake-system`` or ``receive``)."""
    return [sys.executable, str(Path(__file__).resolve()), *args]


def wait_for_output(proc: 'Proc', text: str, timeout: float = 15.0, stream: str = 'stderr'):
    """Poll ``proc``'s stderr (or stdout) until ``text`` appears; fail early if it exits.

    On a time-out the process is sent SIGABRT first: with ``PYTHONFAULTHANDLER`` (set by
    ``ros_env``) it prints every thread's Python stack, which the error then shows (where a
    process hung: in DDS start-up, in an import)."""
    def seen():
        out = proc.stderr if stream == 'stderr' else proc.stdout
        if text in out:
            return True
        if proc.popen.poll() is not None:
            raise AssertionError(f'{proc.args[:4]} exited before printing {text!r}\n'
                                 + proc.describe())
        return False
    try:
        return wait_for(seen, timeout, what=f'{text!r} from {proc.args[:4]}')
    except AssertionError as exc:
        if proc.popen.poll() is not None:
            raise
        proc.send_signal(signal.SIGABRT)
        try:
            proc.popen.wait(5)
        except subprocess.TimeoutExpired:
            pass
        raise AssertionError(f'{exc}\n{proc.describe()}') from None


def start_receiver(topics: Sequence[str], out: str | Path, env: dict[str, str],
                   count: int = 0, timeout: float = 30.0, extra: Sequence[str] = ()) -> 'Proc':
    """Start the ``receive`` helper (see ``_receiver_main``) and return it once subscribed.

    The receiver is the tests' instrument, not the product: its DDS participant's creation
    has hung at start-up on a loaded machine, rarely (Fast DDS's shared-memory transport has
    known start-up hangs), so one not ready in 20 s has its stack shown in a warning and is
    started once more. Use as ``with start_receiver(...) as rx:``."""
    args = helper_command('receive', '--topics', *topics, '--count', str(count),
                          '--timeout', repr(float(timeout)), '--out', str(out), *extra)
    for attempt in (1, 2):
        rx = Proc(args, env=env)
        try:
            wait_for_output(rx, 'receiver: ready', timeout=20)
            return rx
        except AssertionError as exc:
            rx.__exit__(None, None, None)
            if attempt == 2:
                raise
            import warnings
            warnings.warn(f'receiver start-up hung; starting it again\n{exc}')


# --- the fake system ---------------------------------------------------------------------------

#: Topic -> type of everything the fake system publishes (the recorder's default topics).
FAKE_TOPICS: dict[str, str] = {
    'pose': 'geometry_msgs/msg/PoseStamped',
    'twist': 'geometry_msgs/msg/TwistStamped',
    'odom': 'nav_msgs/msg/Odometry',
    'forcing': 'std_msgs/msg/Float64MultiArray',
    'heading_goal': 'std_msgs/msg/Float64',
    'course_goal': 'std_msgs/msg/Float64',
    'goal_pose': 'geometry_msgs/msg/PoseStamped',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'heading_controller_node/status': 'std_msgs/msg/String',
}
#: Stamp of message 0, s (an arbitrary sim-like epoch).
FAKE_T0_S = 1000.0
#: Speed of the fake robot, m/s, and its turning time constant, s.
FAKE_SPEED_M_S = 2e-6
FAKE_TURN_TAU_S = 0.5
#: The heading goals the fake controller commands, at message index fractions 0 and 1/2.
FAKE_HEADING_GOALS = (0.8, -0.4)


def fake_heading(t: float, duration: float) -> float:
    """Heading of the fake robot at ``t`` s after start: first-order approach to the goal."""
    if t < duration / 2:
        return FAKE_HEADING_GOALS[0] * (1 - math.exp(-t / FAKE_TURN_TAU_S))
    h_mid = FAKE_HEADING_GOALS[0] * (1 - math.exp(-duration / 2 / FAKE_TURN_TAU_S))
    g = FAKE_HEADING_GOALS[1]
    return g + (h_mid - g) * math.exp(-(t - duration / 2) / FAKE_TURN_TAU_S)


def fake_position(t: float) -> tuple[float, float]:
    """Position (m) of the fake robot: a circle of radius 5 um travelled at FAKE_SPEED_M_S."""
    r = 5e-6
    w = FAKE_SPEED_M_S / r
    return r * math.sin(w * t), r * (1 - math.cos(w * t))


def fake_message(topic: str, i: int, rate_hz: float, count: int):
    """The ``i``-th message the fake system publishes on ``topic`` (deterministic)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64, Float64MultiArray, String

    t = i / rate_hz
    duration = count / rate_hz
    stamp_ns = int(round((FAKE_T0_S + t) * 1e9))
    stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    phi = fake_heading(t, duration)
    x, y = fake_position(t)
    if topic in ('pose', 'goal_pose', 'odom'):
        msg = Odometry() if topic == 'odom' else PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = 'odom'
        pose = msg.pose.pose if topic == 'odom' else msg.pose
        if topic == 'goal_pose':
            pose.position.x, pose.position.y = 1e-5 * (i + 1), -2e-5
        else:
            pose.position.x, pose.position.y = x, y
        pose.orientation.z = math.sin(phi / 2)
        pose.orientation.w = math.cos(phi / 2)
        if topic == 'odom':
            msg.child_frame_id = 'base_link'
            msg.twist.twist.linear.x = FAKE_SPEED_M_S
            msg.pose.covariance[0] = 1e-12 * i
        return msg
    if topic == 'twist':
        msg = TwistStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = 'base_link'
        msg.twist.linear.x = FAKE_SPEED_M_S
        msg.twist.angular.z = 0.01 * i
        return msg
    if topic == 'forcing':
        return Float64MultiArray(data=[20.0 + 0.1 * i, 8.0 - 0.05 * i, 1.18e-6 * (1 + i / count)])
    if topic == 'heading_goal':
        return Float64(data=FAKE_HEADING_GOALS[0] if i < count // 2 else FAKE_HEADING_GOALS[1])
    if topic == 'course_goal':
        return Float64(data=0.25 * i)
    if topic == '/diagnostics':
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='fake: dynamics',
                                       message=f'tick {i}', hardware_id='sim',
                                       values=[KeyValue(key='i', value=str(i))])]
        return msg
    if topic == 'heading_controller_node/status':
        return String(data=json.dumps({'phi0': phi + 0.01, 'mode': 'heading', 'i': i}))
    raise KeyError(topic)


def record_fake_run(domain_id: int, output, *params: str, count: int = 60,
                    rate_hz: float = 50.0, fake_args: tuple = ()) -> str:
    """Run recorder_node (``output:=<output>`` and ``params``), then the fake system, then
    SIGINT the recorder; return the recorder's stderr. The recorder starts first so the topics
    appear late."""
    args = python_module('bd_ros.nodes.recorder_node', '--ros-args', '-p', f'output:={output}')
    for p in params:
        args += ['-p', p]
    with Proc(args, env=ros_env(domain_id)) as rec:
        wait_for_output(rec, 'recording to', timeout=15)
        with Proc(helper_command('fake-system', '--rate', str(rate_hz), '--count', str(count),
                                 *fake_args), env=ros_env(domain_id)) as fake:
            assert fake.wait(timeout=40) == 0, fake.describe()
        rec.send_signal(signal.SIGINT)
        assert rec.wait(timeout=15) == 0, rec.describe()
        return rec.stderr


def _fake_system_main(argv: list[str]) -> int:
    """Publish ``--count`` messages per topic at ``--rate`` Hz once every topic has a subscriber.

    Writes ``--plan`` (JSON: topics, count, rate) when done; exits 0 when all messages were
    acknowledged by the subscribers, 3 on a timeout.
    """
    import argparse
    import importlib

    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    p = argparse.ArgumentParser()
    p.add_argument('--rate', type=float, default=50.0)
    p.add_argument('--count', type=int, default=50)
    p.add_argument('--topics', nargs='*', default=list(FAKE_TOPICS))
    p.add_argument('--wait-subscribers', type=float, default=15.0)
    p.add_argument('--plan', default='')
    p.add_argument('--forever', action='store_true', help='keep publishing (for SIGKILL tests)')
    args = p.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('fake_system')
    pubs = {}
    for topic in args.topics:
        pkg, _, name = FAKE_TOPICS[topic].split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if topic == 'goal_pose'
                                     else DurabilityPolicy.VOLATILE))
        pubs[topic] = node.create_publisher(cls, topic, qos)
    deadline = time.monotonic() + args.wait_subscribers
    while any(pub.get_subscription_count() < 1 for pub in pubs.values()):
        if time.monotonic() > deadline:
            missing = [t for t, pub in pubs.items() if pub.get_subscription_count() < 1]
            print(f'fake_system: no subscriber on {missing}', file=sys.stderr)
            return 3
        time.sleep(0.01)
    print('fake_system: publishing', file=sys.stderr, flush=True)
    start = time.monotonic()
    i = 0
    while args.forever or i < args.count:
        target = start + i / args.rate
        while (now := time.monotonic()) < target:
            time.sleep(min(target - now, 0.005))
        for topic, pub in pubs.items():
            pub.publish(fake_message(topic, i, args.rate, args.count))
        i += 1
        if args.forever and i % int(args.rate) == 0:
            print(f'fake_system: published {i}', file=sys.stderr, flush=True)
    ok = all(pub.wait_for_all_acked(Duration(seconds=10)) for pub in pubs.values())
    if args.plan:
        Path(args.plan).write_text(json.dumps(
            {'topics': {t: FAKE_TOPICS[t] for t in pubs}, 'count': i, 'rate': args.rate}))
    print(f'fake_system: done, acked={ok}', file=sys.stderr, flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if ok else 3


def _receiver_main(argv: list[str]) -> int:
    """Subscribe raw to ``--topics`` (TOPIC=pkg/msg/Type) and write, to ``--out`` (JSON), the
    receive time (``time.monotonic_ns``) of every message, its bytes (hex) and the publishers'
    QoS; stop after ``--count`` messages in total or ``--timeout`` s, or on SIGINT. With
    ``--source-stamps`` also each message's DDS source timestamp (ns, the publisher's system
    clock when it published: when the publisher sent it, whatever the delivery took), under
    ``source_ns``.

    Prints ``receiver: ready`` on stderr once subscribed.
    """
    import argparse
    import importlib

    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    p = argparse.ArgumentParser()
    p.add_argument('--topics', nargs='+', required=True)
    p.add_argument('--count', type=int, default=0)
    p.add_argument('--timeout', type=float, default=30.0)
    p.add_argument('--out', required=True)
    p.add_argument('--best-effort', action='store_true')
    p.add_argument('--source-stamps', action='store_true')
    args = p.parse_args(argv)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node('test_receiver')
    got: dict[str, list] = {}
    source_ns: dict[str, list] = {}
    total = [0]
    subs = []
    for spec in args.topics:
        topic, type_name = spec.split('=')
        type_name, _, policy = type_name.partition('@')  # T=pkg/msg/Type@best_effort
        pkg, _, name = type_name.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
        got[topic] = []
        source_ns[topic] = []
        best_effort = args.best_effort or policy == 'best_effort'
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=(ReliabilityPolicy.BEST_EFFORT if best_effort
                                      else ReliabilityPolicy.RELIABLE),
                         durability=DurabilityPolicy.VOLATILE)

        def cb(data, topic=topic):
            got[topic].append((time.monotonic_ns(), data.hex()))
            total[0] += 1

        def cb_info(data, info, topic=topic):
            source_ns[topic].append(info['source_timestamp'])
            cb(data, topic)
        subs.append(node.create_subscription(cls, topic, cb_info if args.source_stamps else cb,
                                             qos, raw=True))
    try:
        if args.source_stamps:  # the events executor cannot hand a raw message its info
            raise ImportError
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    except ImportError:
        executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    print('receiver: ready', file=sys.stderr, flush=True)
    deadline = time.monotonic() + args.timeout
    while not stop and time.monotonic() < deadline and (args.count <= 0
                                                         or total[0] < args.count):
        executor.spin_once(timeout_sec=0.05)
    qos_seen = {}
    for topic in got:
        qos_seen[topic] = [{'reliability': e.qos_profile.reliability.name.lower(),
                            'durability': e.qos_profile.durability.name.lower()}
                           for e in node.get_publishers_info_by_topic(topic)]
    doc = {'messages': got, 'publisher_qos': qos_seen}
    if args.source_stamps:
        doc['source_ns'] = source_ns
    Path(args.out).write_text(json.dumps(doc))
    print(f'receiver: done, {total[0]} messages', file=sys.stderr, flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'fake-system':
        sys.exit(_fake_system_main(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == 'receive':
        sys.exit(_receiver_main(sys.argv[2:]))
    print('usage: ros_helpers.py fake-system [--rate HZ] [--count N] [--plan FILE]\n'
          '       ros_helpers.py receive --topics T=pkg/msg/Type ... --out FILE [--count N]',
          file=sys.stderr)
    sys.exit(2)
