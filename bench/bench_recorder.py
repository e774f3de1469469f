"""Benchmark of the recorder and the replay (real processes, loopback DDS).

``python bench/bench_recorder.py [--rates 2000 5000 8000 10000] [--duration 5] [--topics 5]``

Recorder: for each total message rate, a publisher process sends PoseStamped messages spread over
``--topics`` topics (reliable, 1 ms batches) to a running recorder_node; reported are the rate
actually offered, the messages recorded, those lost, and the recorder's CPU (user + system time
over the publishing window, in % of one core). The target is >= 5000 msg/s with no loss under 50%.

Replay: a 200 Hz log of ``--replay-duration`` s is replayed at --rate 1 into a subscriber
process; reported is the error of the received inter-message intervals against the recorded ones
(median, p99, max) next to the machine's own wake-up lateness measured meanwhile (a sleeping
thread), which bounds what any program can do on a loaded machine.

Run from the repository root with the ROS environment of the README (``AMENT_PREFIX_PATH``).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def _env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [p for p in env.get('PYTHONPATH', '')
                                                        .split(os.pathsep) if p])
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _wait_line(proc: subprocess.Popen, text: str, timeout: float) -> str:
    """Read proc's stderr lines until one contains ``text``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            raise RuntimeError(f'process exited before {text!r}')
        if text in line:
            return line
    raise RuntimeError(f'timed out waiting for {text!r}')


def _drain(proc: subprocess.Popen) -> None:
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()


# --- child modes -------------------------------------------------------------------------------

def publisher_main(argv) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    p = argparse.ArgumentParser()
    p.add_argument('--rate', type=float, required=True)
    p.add_argument('--duration', type=float, required=True)
    p.add_argument('--topics', type=int, required=True)
    p.add_argument('--first-topic', type=int, default=0)
    a = p.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node(f'bench_publisher_{a.first_topic}')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                     reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(PoseStamped, f'bench_{k}', qos)
            for k in range(a.first_topic, a.first_topic + a.topics)]
    msg = PoseStamped()
    msg.header.frame_id = 'odom'
    deadline = time.monotonic() + 20
    while any(pub.get_subscription_count() < 1 for pub in pubs):
        if time.monotonic() > deadline:
            print('publisher: no subscriber', file=sys.stderr, flush=True)
            return 3
        time.sleep(0.01)
    print('publisher: start', file=sys.stderr, flush=True)
    total = int(a.rate * a.duration)
    t0 = time.monotonic()
    sent = 0
    while sent < total:
        due = min(total, int((time.monotonic() - t0) * a.rate) + 1)
        while sent < due:
            msg.header.stamp.nanosec = sent % 1_000_000_000
            pubs[sent % a.topics].publish(serialize_message(msg))
            sent += 1
        time.sleep(0.001)
    elapsed = time.monotonic() - t0
    print(f'publisher: done {sent} {elapsed:.6f}', file=sys.stderr, flush=True)
    for pub in pubs:
        pub.wait_for_all_acked(Duration(seconds=10))
    print('publisher: acked', file=sys.stderr, flush=True)
    return 0


def receiver_main(argv) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.experimental import EventsExecutor
    p = argparse.ArgumentParser()
    p.add_argument('--count', type=int, required=True)
    p.add_argument('--out', required=True)
    a = p.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('bench_receiver')
    times = []
    node.create_subscription(PoseStamped, 'pose', lambda d: times.append(time.monotonic_ns()),
                             100, raw=True)
    ex = EventsExecutor()
    ex.add_node(node)
    print('receiver: ready', file=sys.stderr, flush=True)
    deadline = time.monotonic() + 120
    while len(times) < a.count and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    Path(a.out).write_text(json.dumps(times))
    return 0


# --- benchmarks --------------------------------------------------------------------------------

def bench_recorder(rate: float, duration: float, topics: int, domain_id: int, tmp: Path,
                   publishers: int = 1) -> dict:
    from bd_ros import logio
    out = tmp / f'rec_{int(rate)}.mcap'
    env = _env(domain_id)
    topic_list = '[' + ', '.join(f'bench_{k}' for k in range(topics)) + ']'
    rec = subprocess.Popen([sys.executable, '-m', 'bd_ros.nodes.recorder_node', '--ros-args',
                            '-p', f'output:={out}', '-p', 'output_format:=mcap',
                            '-p', f'topics:={topic_list}', '-p', 'queue_depth:=5000',
                            '-p', 'query_nodes:=[""]'],
                           env=env, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        _wait_line(rec, 'recording to', 30)
        _drain(rec)
        per = topics // publishers
        pubs = [subprocess.Popen([sys.executable, __file__, 'publish',
                                  '--rate', str(rate / publishers), '--duration', str(duration),
                                  '--topics', str(per), '--first-topic', str(k * per)],
                                 env=env, cwd=REPO, stderr=subprocess.PIPE, text=True)
                for k in range(publishers)]
        for pub in pubs:
            _wait_line(pub, 'publisher: start', 40)
        cpu0, wall0 = _cpu_seconds(rec.pid), time.monotonic()
        dones = [_wait_line(pub, 'publisher: done', duration * 5 + 30).split() for pub in pubs]
        cpu1, wall1 = _cpu_seconds(rec.pid), time.monotonic()
        for pub in pubs:
            _wait_line(pub, 'publisher: acked', 30)
            pub.wait(timeout=30)
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
    finally:
        for proc in (rec,):
            if proc.poll() is None:
                proc.kill()
    sent = sum(int(d[2]) for d in dones)
    elapsed = max(float(d[3]) for d in dones)
    recorded = logio.LogReader(out).message_count
    return {'target_rate': rate, 'offered_rate': sent / elapsed, 'sent': sent,
            'recorded': recorded, 'lost': sent - recorded,
            'recorder_cpu_percent': 100 * (cpu1 - cpu0) / (wall1 - wall0)}


def bench_replay(duration: float, domain_id: int, tmp: Path) -> dict:
    import numpy as np
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message

    from bd_ros import logio
    path = tmp / 'replay_src'
    w = logio.LogWriter(path)
    cid = w.add_topic('/pose', 'geometry_msgs/msg/PoseStamped')
    rng = random.Random(1)
    t, log_ns = 10**18, []
    for _ in range(int(duration * 200)):
        t += 5_000_000 + rng.randrange(-2_000_000, 2_000_000)  # 200 Hz with jitter
        w.write(cid, serialize_message(PoseStamped()), t)
        log_ns.append(t)
    w.close()
    env = _env(domain_id)
    out = tmp / 'received.json'
    rx = subprocess.Popen([sys.executable, __file__, 'receive', '--count', str(len(log_ns)),
                           '--out', str(out)], env=env, cwd=REPO, stderr=subprocess.PIPE,
                          text=True)
    _wait_line(rx, 'receiver: ready', 30)
    lateness: list[float] = []
    stop = threading.Event()

    def sleeper():
        while not stop.is_set():
            target = time.monotonic() + 0.005
            time.sleep(0.005)
            lateness.append(time.monotonic() - target)
    th = threading.Thread(target=sleeper, daemon=True)
    th.start()
    rp = subprocess.run([sys.executable, '-m', 'bd_ros.nodes.replay_node', str(path),
                         '--wait-for-subscribers', '20', '--quiet'], env=env, cwd=REPO,
                        timeout=duration * 3 + 60)
    rx.wait(timeout=60)
    stop.set()
    th.join()
    recv = np.array(json.loads(out.read_text()), float)
    err = np.abs(np.diff(recv) - np.diff(np.array(log_ns, float))) / 1e6
    late = np.array(lateness) * 1e3
    return {'messages': len(recv), 'replay_exit': rp.returncode,
            'interval_error_ms': {'median': float(np.median(err)),
                                  'p99': float(np.percentile(err, 99)), 'max': float(err.max())},
            'machine_wakeup_lateness_ms': {'median': float(np.median(late)),
                                           'p99': float(np.percentile(late, 99))}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rates', type=float, nargs='+', default=[2000, 5000, 8000, 10000])
    p.add_argument('--duration', type=float, default=5.0, help='publishing time per rate, s')
    p.add_argument('--topics', type=int, default=6)
    p.add_argument('--publishers', type=int, default=2,
                   help='publisher processes sharing the topics (one cannot offer 10k msg/s)')
    p.add_argument('--replay-duration', type=float, default=10.0)
    p.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 97)))
    p.add_argument('--json', help='also write the results here')
    a = p.parse_args(argv)
    results = {'recorder': [], 'replay': None,
               'loadavg': Path('/proc/loadavg').read_text().split()[:3]}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f'{"target":>8} {"offered":>9} {"sent":>7} {"recorded":>9} {"lost":>5} '
              f'{"recorder CPU":>13}')
        for rate in a.rates:
            r = bench_recorder(rate, a.duration, a.topics, a.domain_id, tmp, a.publishers)
            results['recorder'].append(r)
            print(f'{r["target_rate"]:>8.0f} {r["offered_rate"]:>9.0f} {r["sent"]:>7} '
                  f'{r["recorded"]:>9} {r["lost"]:>5} {r["recorder_cpu_percent"]:>12.1f}%',
                  flush=True)
        ok = [r for r in results['recorder'] if r['lost'] == 0]
        if ok:
            best = max(ok, key=lambda r: r['offered_rate'])
            print(f'sustained with no loss: {best["offered_rate"]:.0f} msg/s at '
                  f'{best["recorder_cpu_percent"]:.1f}% of one core')
        rp = bench_replay(a.replay_duration, a.domain_id, tmp)
        results['replay'] = rp
        e, m = rp['interval_error_ms'], rp['machine_wakeup_lateness_ms']
        print(f'replay of {rp["messages"]} messages at 200 Hz: interval error median '
              f'{e["median"]:.3f} ms, p99 {e["p99"]:.3f} ms, max {e["max"]:.3f} ms '
              f'(machine wake-up lateness meanwhile: median {m["median"]:.3f} ms, '
              f'p99 {m["p99"]:.3f} ms)')
    print(f'load average at start: {" ".join(results["loadavg"])}')
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'publish':
        sys.exit(publisher_main(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == 'receive':
        sys.exit(receiver_main(sys.argv[2:]))
    sys.exit(main())
