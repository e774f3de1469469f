"""Benchmark of the dynamics node simulating a fluid cell (real processes, loopback DDS).

``python bench/bench_cell.py [--sizes 1 10 100 1000 10000] [--duration 5] [--json OUT]``

Cases, one after the other in the same run, each a ``dynamics_node`` started from a generated
``--params-file`` (robots of varied build on a 3 mm grid, so the cell is dilute):

* ``single``: the node without ``robots`` (one robot, today's node) at 50 Hz - the baseline;
* ``cell N`` for each size, ``robot_topics: false`` (``poses`` only) at 50 Hz, and for
  N = 10,000 also at 10 Hz;
* ``cell N topics`` for N = 1 and 10, ``robot_topics: true`` (every robot's pose, twist, odom).

Markers are off (``marker_rate_hz: 0``: one marker namespace per robot is for looking at small
cells), diagnostics at 1 Hz (the cell status, with the close-pair check). A probe process
subscribes to ``poses`` (or ``pose`` for ``single``) and counts what it receives for
``--duration`` s after a warm-up, while psutil measures the node's CPU (user + system) over the
same window, in % of one core. Printed: the rate received, CPU, CPU per tick, CPU per robot-tick,
and the cost per tick against the single-robot node's.

Targets: 1,000 robots at 50 Hz under 50% of one core, received at 50 Hz in another process;
10,000 robots at 10 Hz.
Run from the repository root with the ROS environment of the README (``AMENT_PREFIX_PATH``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'tests'))

FORCING = (200.0, 80.0, 9.5e-6)


def cell_yaml(n: int, rate_hz: float, robot_topics: bool, path: Path) -> None:
    """A cell of ``n`` robots of varied build (radii, rest length, excess mass, spring) on a
    3 mm grid; ``n == 0``: the single robot."""
    params = {'forcing_a_m_s2': FORCING[0], 'forcing_b_m_s2': FORCING[1],
              'stiffness_n_m': FORCING[2], 'update_rate_hz': rate_hz, 'marker_rate_hz': 0.0,
              'path_rate_hz': 0.0 if n else 2.0, 'diagnostics_rate_hz': 1.0}
    if n:
        side = math.ceil(math.sqrt(n))
        names = [f'r{i}' for i in range(n)]
        params['robots'] = names
        params['robot_topics'] = robot_topics
        for i, name in enumerate(names):
            params[name] = {
                'radius1_m': 26e-6 - 4e-6 * (i % 3) / 2, 'radius2_m': 14e-6,
                'rest_length_m': 1.5e-3 - 2e-4 * (i % 4) / 3,
                'excess_mass_kg': 8e-12 * (1 + (i % 5) / 4),
                'stiffness_scale': 0.5 + (i % 7) / 4,
                'initial_x_m': 3e-3 * (i % side), 'initial_y_m': 3e-3 * (i // side),
                'initial_heading_rad': 0.1 * (i % 31)}
    path.write_text(yaml.safe_dump({'/**/dynamics_node': {'ros__parameters': params}}))


def run_probe(topic: str, target_pid: int, duration: float, warmup: float, out: str) -> int:
    """Count raw messages on ``topic`` over ``duration`` s after ``warmup`` s; the target's CPU
    over the same window."""
    import psutil
    import rclpy
    from geometry_msgs.msg import PoseArray, PoseStamped
    from rclpy.serialization import deserialize_message

    cls = PoseArray if topic == 'poses' else PoseStamped
    rclpy.init()
    node = rclpy.create_node('cell_bench_probe')
    got = {'n': 0, 'last': None}

    def on_msg(data: bytes):
        got['n'] += 1
        got['last'] = data
    node.create_subscription(cls, topic, on_msg, 10, raw=True)
    deadline = time.monotonic() + 600.0
    while got['n'] == 0 and time.monotonic() < deadline:     # the node is up (a large cell
        rclpy.spin_once(node, timeout_sec=0.1)                  # takes a while to declare)
    end = time.monotonic() + warmup
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    target = psutil.Process(target_pid)
    n0, cpu0, t0 = got['n'], target.cpu_times(), time.monotonic()
    end = t0 + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    n1, cpu1, t1 = got['n'], target.cpu_times(), time.monotonic()
    last = deserialize_message(got['last'], cls)
    robots = len(last.poses) if cls is PoseArray else 1
    cpu = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
    Path(out).write_text(json.dumps({'received_hz': (n1 - n0) / (t1 - t0),
                                     'cpu_percent': 100.0 * cpu / (t1 - t0),
                                     'robots_in_message': robots}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def measure(label: str, n: int, rate_hz: float, robot_topics: bool, duration: float,
            tmp: Path) -> dict:
    from ros_helpers import domain_id_lease, ros_env
    params = tmp / f'{label.replace(" ", "_")}.yaml'
    cell_yaml(n, rate_hz, robot_topics, params)
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    out = tmp / 'probe.json'
    with domain_id_lease() as domain:
        env = ros_env(domain)
        t_start = time.monotonic()
        node = subprocess.Popen([exe, '--ros-args', '--params-file', str(params)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            probe = subprocess.run(
                [sys.executable, __file__, '--probe', 'poses' if n else 'pose', str(node.pid),
                 str(duration), str(out)], env=env, timeout=900)
            if probe.returncode:
                raise RuntimeError(f'{label}: the probe failed')
        finally:
            node.send_signal(signal.SIGINT)
            try:
                node.wait(30)
            except subprocess.TimeoutExpired:
                node.kill()
    r = json.loads(out.read_text())
    ticks_per_s = rate_hz
    r.update(label=label, robots=max(n, 1), rate_hz=rate_hz, robot_topics=robot_topics,
             start_to_end_s=time.monotonic() - t_start,
             cpu_ms_per_tick=10.0 * r['cpu_percent'] / ticks_per_s)
    r['cpu_us_per_robot_tick'] = 1000.0 * r['cpu_ms_per_tick'] / max(n, 1)
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sizes', type=int, nargs='+', default=[1, 10, 100, 1000, 10000])
    ap.add_argument('--duration', type=float, default=5.0, help='measured window [s]')
    ap.add_argument('--json', help='write the results here too')
    ap.add_argument('--probe', nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe:
        topic, pid, duration, out = args.probe
        return run_probe(topic, int(pid), float(duration), 2.0, out)
    if not os.environ.get('AMENT_PREFIX_PATH'):
        print('bench_cell: set up the ROS environment first (README)', file=sys.stderr)
        return 2
    cases = [('single', 0, 50.0, False)]
    for n in args.sizes:
        cases.append((f'cell {n}', n, 50.0, False))
        if n >= 10000:
            cases.append((f'cell {n} @10Hz', n, 10.0, False))
    for n in (1, 10):
        if n in args.sizes:
            cases.append((f'cell {n} topics', n, 50.0, True))
    results = []
    with tempfile.TemporaryDirectory() as d:
        for label, n, rate, topics in cases:
            r = measure(label, n, rate, topics, args.duration, Path(d))
            results.append(r)
            print(f'  measured {label}: {r["cpu_percent"]:.1f}% CPU, '
                  f'{r["received_hz"]:.1f} Hz received', file=sys.stderr, flush=True)
    base = results[0]['cpu_ms_per_tick']
    print(f'{"case":>18} {"robots":>7} {"rate":>6} {"received":>9} {"CPU":>7} '
          f'{"ms/tick":>8} {"us/robot-tick":>14} {"tick vs single":>15}')
    for r in results:
        print(f'{r["label"]:>18} {r["robots"]:>7} {r["rate_hz"]:>5g}Hz '
              f'{r["received_hz"]:>7.1f}Hz {r["cpu_percent"]:>6.1f}% {r["cpu_ms_per_tick"]:>8.3f} '
              f'{r["cpu_us_per_robot_tick"]:>14.2f} {r["cpu_ms_per_tick"] / base:>14.2f}x')
    targets = {r['label']: r for r in results}
    if 'cell 1000' in targets:
        r = targets['cell 1000']
        ok = r['cpu_percent'] < 50.0 and r['received_hz'] > 0.97 * 50.0
        print(f'target 1000 robots at 50 Hz under 50% of a core, received at 50 Hz: '
              f'{"met" if ok else "NOT met"} ({r["cpu_percent"]:.1f}%, '
              f'{r["received_hz"]:.1f} Hz)')
    if 'cell 10000 @10Hz' in targets:
        r = targets['cell 10000 @10Hz']
        ok = r['received_hz'] > 0.97 * 10.0 and r['cpu_percent'] < 100.0
        print(f'target 10000 robots at 10 Hz: {"met" if ok else "NOT met"} '
              f'({r["cpu_percent"]:.1f}%, {r["received_hz"]:.1f} Hz)')
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
