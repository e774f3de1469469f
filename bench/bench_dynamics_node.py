"""Benchmark of the dynamics node at update_rate_hz 1000 (real processes, loopback DDS).

``python bench/bench_dynamics_node.py [--rate 1000] [--duration 5] [--cycles 400]``

Two targets are measured the same way, one after the other, in the same run:

* ``bare``: rclpy's own minimal node of the same shape (a 1 kHz timer on the node clock
  publishing one ``PoseStamped`` that reflects the latest ``forcing`` command) - the baseline;
* ``dynamics_node``: the installed console script, ``update_rate_hz`` = ``--rate``, the default
  robot (publishing ``pose``, ``twist`` and ``odom`` every tick, plus markers, path and
  diagnostics at their default rates).

A probe process (another process, like any user) subscribes to ``pose`` and ``/diagnostics``
and publishes ``forcing``:

1. rate: for ``--duration`` s under a constant forcing it counts the poses received; the
   target's CPU (user + system, psutil) over the same window, in % of one core; for the dynamics
   node the poses it published in the window (its ``published_ticks`` diagnostic) give the loss;
2. latency: ``--cycles`` times, it commands zero forcing, waits until the pose stands still (two
   equal consecutive positions), commands a non-zero forcing and times the first pose received
   that moved (the first that reflects the command): median and p99 of forcing -> pose.

Targets: 1000/s received with no loss, CPU under 25% of one core, latency p99 < 5 ms.
Run from the repository root with the ROS environment of the README (``AMENT_PREFIX_PATH``).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'tests'))

FORCING = [200.0, 80.0, 9.5e-6]         # m/s^2, m/s^2, N/m: within the default limits
ZERO = [0.0, 0.0, 9.5e-6]


# --------------------------------------------------------------------------- the bare baseline

def run_bare(rate: float) -> int:
    """rclpy's minimal node of the dynamics node's shape: forcing subscription, timer, one
    PoseStamped per tick."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('bare_publisher')
    pub = node.create_publisher(PoseStamped, 'pose', 10)
    latest = {'a': 0.0, 'x': 0.0}

    def on_forcing(msg):
        latest['a'] = msg.data[0] if msg.data else 0.0

    def on_tick():
        # A trivial "robot": moves along x while the forcing is non-zero, stands still
        # otherwise (what the probe's latency detection relies on, as for the real node).
        latest['x'] += latest['a'] * 1e-9 / rate
        msg = PoseStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = 'odom'
        msg.pose.position.x = latest['x']
        msg.pose.orientation.w = 1.0
        pub.publish(msg)

    node.create_subscription(Float64MultiArray, 'forcing', on_forcing, 10)
    node.create_timer(1.0 / rate, on_tick)
    print('bare_publisher: ready', file=sys.stderr, flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- the probe

def run_probe(target_pid: int, duration: float, cycles: int, out: str) -> int:
    import psutil
    import rclpy
    import rclpy.serialization
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    # A lean instrument: no parameter services or rosout (a smaller wait set to serve).
    node = rclpy.create_node('bench_probe', start_parameter_services=False,
                             enable_rosout=False)
    forcing_pub = node.create_publisher(Float64MultiArray, 'forcing', 10)
    lock = threading.Lock()
    st = {'count': 0, 'counting': False, 'last_pos': None, 'phase': None, 't_send': 0.0,
          'prev_equal': 0, 'latencies': [], 'stamps': [], 'diag': []}
    moved, still = threading.Event(), threading.Event()

    # The probe reads poses raw (as `ros2 topic hz` does): stamp and position straight from
    # the CDR bytes, so that its own decoding cost stays out of the figures it measures.
    from bd_ros.nodes.cdr_patch import CdrPatcher
    template = PoseStamped()
    template.header.frame_id = 'odom'
    size = len(rclpy.serialization.serialize_message(template))
    (sec_st, sec_off), (ns_st, ns_off), (x_st, x_off), (y_st, y_off) = CdrPatcher.locate(
        template, [('header.stamp.sec', 'i'), ('header.stamp.nanosec', 'I'),
                   ('pose.position.x', 'd'), ('pose.position.y', 'd')])

    def on_pose(data: bytes):
        t = time.monotonic()
        if len(data) != size:
            raise SystemExit(f'probe: a pose of {len(data)} bytes, not {size} (frame id odom)')
        pos = (x_st.unpack_from(data, x_off)[0], y_st.unpack_from(data, y_off)[0])
        with lock:
            if st['counting']:
                st['count'] += 1
                st['stamps'].append(sec_st.unpack_from(data, sec_off)[0] * 10**9
                                    + ns_st.unpack_from(data, ns_off)[0])
            last, st['last_pos'] = st['last_pos'], pos
            if st['phase'] == 'await_still':
                st['prev_equal'] = st['prev_equal'] + 1 if pos == last else 0
                if st['prev_equal'] >= 1:
                    st['phase'] = None
                    still.set()
            elif st['phase'] == 'await_move' and t >= st['t_send'] and last is not None \
                    and pos != last:
                st['latencies'].append(t - st['t_send'])
                st['phase'] = None
                moved.set()

    def on_diag(msg):
        for s in msg.status:
            kv = {k.key: k.value for k in s.values}
            if 'published_ticks' in kv:
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                st['diag'].append((stamp, int(kv['published_ticks'])))

    # Depth 100: a probe briefly starved on a loaded machine must not count its own drops as
    # the node's losses.
    node.create_subscription(PoseStamped, 'pose', on_pose, 100, raw=True)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    def wait(cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise SystemExit(f'probe: timed out waiting for {what}')
            time.sleep(0.01)

    wait(lambda: forcing_pub.get_subscription_count() > 0 and st['last_pos'] is not None, 30,
         'the target')
    forcing_pub.publish(Float64MultiArray(data=FORCING))
    time.sleep(1.0)                                         # settle (discovery, first ticks)
    target = psutil.Process(target_pid)
    # 1. rate, CPU and loss over the window.
    cpu0, t0 = target.cpu_times(), time.monotonic()
    with lock:
        st['counting'] = True
    time.sleep(duration)
    with lock:
        st['counting'] = False
    cpu1, t1 = target.cpu_times(), time.monotonic()
    window = t1 - t0
    cpu = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / window * 100.0
    stamps = st['stamps']
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    result = {'received': st['count'], 'window_s': window, 'rate_hz': st['count'] / window,
              'cpu_percent': cpu,
              'max_gap_ms': max(gaps) / 1e6 if gaps else None}
    if st['diag']:
        # Loss, exactly: the node counts the poses it published up to each diagnostics stamp
        # (same thread, so a tick is either before or after); compare with the poses received
        # whose stamps fall between two such reports inside the counting window.
        inside = [d for d in st['diag'] if stamps and stamps[0] < d[0] < stamps[-1] - 2 * 10**8]
        if len(inside) >= 2:
            (s0, n0), (s1, n1) = inside[0], inside[-1]
            got = sum(1 for s in stamps if s0 < s <= s1)
            result['loss'] = {'published': n1 - n0, 'received': got, 'lost': n1 - n0 - got,
                              'span_s': (s1 - s0) * 1e-9}
    # 2. forcing -> first pose that reflects it.
    for _ in range(cycles):
        still.clear()
        with lock:
            st['phase'], st['prev_equal'] = 'await_still', 0
        forcing_pub.publish(Float64MultiArray(data=ZERO))
        if not still.wait(5.0):
            raise SystemExit('probe: the pose never stood still under zero forcing')
        moved.clear()
        with lock:
            st['t_send'] = time.monotonic()
            st['phase'] = 'await_move'
        forcing_pub.publish(Float64MultiArray(data=FORCING))
        if not moved.wait(5.0):
            raise SystemExit('probe: no pose reflected the forcing within 5 s')
    lat = sorted(st['latencies'])
    result['latency_ms'] = {'n': len(lat), 'median': lat[len(lat) // 2] * 1e3,
                            'p99': lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e3,
                            'max': lat[-1] * 1e3}
    Path(out).write_text(json.dumps(result))
    rclpy.try_shutdown()
    spinner.join(2.0)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    return 0


# --------------------------------------------------------------------------- the driver

def measure(name: str, cmd: list[str], env: dict, args) -> dict:
    import tempfile
    out = tempfile.mktemp(suffix='.json')
    target = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
    try:
        probe = subprocess.run(
            [sys.executable, __file__, '--role', 'probe', '--target-pid', str(target.pid),
             '--duration', str(args.duration), '--cycles', str(args.cycles), '--out', out],
            env=env, timeout=120, capture_output=True, text=True)
        if probe.returncode != 0:
            raise RuntimeError(f'{name}: probe failed: {probe.stderr[-2000:]}')
        result = json.loads(Path(out).read_text())
    finally:
        target.send_signal(signal.SIGINT)
        try:
            rc = target.wait(5)
        except subprocess.TimeoutExpired:
            target.kill()
            rc = 'killed'
        if os.path.exists(out):
            os.unlink(out)
    result['exit_status'] = rc
    return result


def _print(name: str, r: dict, rate: float) -> None:
    lat = r['latency_ms']
    loss = ''
    if 'loss' in r:
        lo = r['loss']
        loss = (f", lost {lo['lost']} of {lo['published']} published in {lo['span_s']:.2f} s "
                f"(by the node's own count)")
    print(f"{name:>14}: received {r['rate_hz']:7.1f}/s of {rate:g}/s{loss}; max stamp gap "
          f"{r['max_gap_ms']:.2f} ms")
    print(f"{'':>14}  CPU {r['cpu_percent']:5.1f}% of one core; forcing -> first reflecting "
          f"pose: median {lat['median']:.3f} ms, p99 {lat['p99']:.3f} ms, max "
          f"{lat['max']:.3f} ms (n = {lat['n']}); exit status {r['exit_status']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--role', choices=('driver', 'bare', 'probe'), default='driver')
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--duration', type=float, default=5.0)
    p.add_argument('--cycles', type=int, default=400)
    p.add_argument('--target-pid', type=int, default=0)
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    if args.role == 'bare':
        return run_bare(args.rate)
    if args.role == 'probe':
        return run_probe(args.target_pid, args.duration, args.cycles, args.out)

    from ros_helpers import domain_id_lease, ros_env
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    with domain_id_lease() as domain:
        env = ros_env(domain)
        print(f'dynamics node benchmark: update_rate_hz {args.rate:g}, window {args.duration:g} '
              f's, {args.cycles} latency cycles, {os.cpu_count()} cores, load average '
              f'{os.getloadavg()[0]:.2f}')
        bare = measure('bare rclpy', [sys.executable, __file__, '--role', 'bare', '--rate',
                                      str(args.rate)], env, args)
        _print('bare rclpy', bare, args.rate)
        dyn = measure('dynamics_node', [exe, '--ros-args', '-p',
                                        f'update_rate_hz:={args.rate!r}'], env, args)
        _print('dynamics_node', dyn, args.rate)
        print(json.dumps({'bare': bare, 'dynamics_node': dyn}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
