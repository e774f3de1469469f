"""Benchmark of reading a large log: ``bd-log info`` and bd_ros's reader against ``rosbags``.

``python bench/bench_log_read.py [--size-gb 1.0] [--keep DIR]``

Builds, in a temporary directory removed afterwards, a bd_ros bag of ``--size-gb`` GB (on disk)
with what the dynamics node publishes at every tick: ``pose`` (PoseStamped), ``twist``
(TwistStamped) and ``odom`` (Odometry), 1 kHz, zstd chunks, written with :class:`LogWriter`
from messages serialized by ``rosbags``' typestore (no rclpy), each with its own stamp and
values. Then runs, each in a fresh process, and prints wall time and peak memory (maximum
resident set of the process, from ``getrusage``):

- ``bd-log info`` on the bag (opens and checks the whole file, prints the summary);
- bd_ros's ``LogReader.messages()`` iterating every message;
- ``rosbags.rosbag2.Reader`` iterating every message of the same bag (raw bytes), the baseline.

Run from the repository root with the project's environment (``.venv/bin/python``).
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

TICK_NS = 1_000_000
# Distinct serialized messages per type, restamped as they are written; a pool larger than a
# chunk keeps the compressor from finding whole repeated messages, as in a real run.
POOL = 8192

_MEASURE = '''
import resource, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
wall = time.perf_counter() - t0
if proc.returncode:
    sys.exit(f'{sys.argv[1:]} failed: {proc.stderr.strip()}')
print(wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
'''

_ITER_BD_ROS = '''
import sys
from bd_ros.logio import LogReader
n = sum(1 for _ in LogReader(sys.argv[1]).messages())
print(n)
'''

_ITER_ROSBAGS = '''
import sys
from rosbags.rosbag2 import Reader
with Reader(sys.argv[1]) as reader:
    n = sum(1 for _ in reader.messages())
print(n)
'''


def _pools():
    """Serialized pose, twist and odom messages (rosbags typestore) with varied values."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    header = T['std_msgs/msg/Header']
    stamp = T['builtin_interfaces/msg/Time']
    point, quat = T['geometry_msgs/msg/Point'], T['geometry_msgs/msg/Quaternion']
    vec, twist = T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Twist']
    pose = T['geometry_msgs/msg/Pose']
    import numpy as np
    rng = np.random.default_rng(20130717)
    pools = {'pose': [], 'twist': [], 'odom': []}
    for i in range(POOL):
        x, y, yaw, vy, wz = rng.normal(size=5) * (1e-4, 1e-4, 3.0, 1e-6, 1e-3)
        h = header(stamp=stamp(sec=0, nanosec=0), frame_id='odom')
        p = pose(position=point(x=x, y=y, z=0.0),
                 orientation=quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        tw = twist(linear=vec(x=0.0, y=vy, z=0.0), angular=vec(x=0.0, y=0.0, z=wz))
        pools['pose'].append(store.serialize_cdr(
            T['geometry_msgs/msg/PoseStamped'](header=h, pose=p), 'geometry_msgs/msg/PoseStamped'))
        pools['twist'].append(store.serialize_cdr(
            T['geometry_msgs/msg/TwistStamped'](header=header(stamp=h.stamp, frame_id='base_link'),
                                                twist=tw), 'geometry_msgs/msg/TwistStamped'))
        cov = np.zeros(36)
        cov[::7] = rng.uniform(1e-14, 1e-12, size=6)
        pools['odom'].append(store.serialize_cdr(T['nav_msgs/msg/Odometry'](
            header=h, child_frame_id='base_link',
            pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=p, covariance=cov),
            twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=tw, covariance=cov)),
            'nav_msgs/msg/Odometry'))
    return pools


def build(path: Path, size_bytes: int) -> int:
    """Write the bag; return its message count."""
    import struct
    from bd_ros import logio
    pools = {k: [bytearray(b) for b in v] for k, v in _pools().items()}
    types = {'pose': 'geometry_msgs/msg/PoseStamped', 'twist': 'geometry_msgs/msg/TwistStamped',
             'odom': 'nav_msgs/msg/Odometry'}
    w = logio.LogWriter(path, chunk_duration_s=1.0)
    ids = {k: w.add_topic('/' + k, t, qos_profiles=[logio.default_qos_profile()])
           for k, t in types.items()}
    w.add_metadata(logio.RUN_CONFIG_PREFIX + 'dynamics_node', {'model': 'averaged'})
    mcap_file = w.path
    count, tick, t0 = 0, 0, 10**18
    pack = struct.Struct('<iI').pack_into
    while True:
        t = t0 + tick * TICK_NS
        for k, cid in ids.items():
            data = pools[k][tick % POOL]
            pack(data, 4, t // 10**9, t % 10**9)     # the header stamp follows the CDR header
            w.write(cid, bytes(data), t)
            count += 1
        tick += 1
        if tick % 20000 == 0 and mcap_file.stat().st_size >= size_bytes:
            break
    w.close()
    return count


def measure(cmd: list[str]) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MB) of ``cmd`` run in a fresh process."""
    out = subprocess.run([sys.executable, '-c', _MEASURE, *cmd], check=True,
                         capture_output=True, text=True, cwd=REPO).stdout.split()
    return float(out[0]), int(out[1]) / 1024.0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--size-gb', type=float, default=1.0, help='log size on disk, GB (1e9 bytes)')
    p.add_argument('--keep', type=Path,
                   help='build the bag here and keep it (an existing bag there is reused)')
    args = p.parse_args()
    tmp = None
    if args.keep is None:
        tmp = Path(tempfile.mkdtemp(prefix='bd_ros_bench_log_'))
        bag = tmp / 'big'
    else:
        bag = args.keep
    try:
        t0 = time.perf_counter()
        if bag.is_dir() and any(bag.glob('*.mcap')):
            from bd_ros import logio
            n = logio.LogReader(bag).message_count
            print(f'reusing {bag}')
        else:
            n = build(bag, int(args.size_gb * 1e9))
            print(f'built {bag} in {time.perf_counter() - t0:.1f} s')
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(f'{size / 1e9:.2f} GB, {n} messages')
        bd_log = shutil.which('bd-log') or str(Path(sys.executable).with_name('bd-log'))
        runs = {
            'bd-log info': [bd_log, 'info', str(bag)],
            'bd_ros LogReader, every message': [sys.executable, '-c', _ITER_BD_ROS, str(bag)],
            'rosbags Reader, every message': [sys.executable, '-c', _ITER_ROSBAGS, str(bag)],
        }
        results = {}
        print(f'{"reading":<34} {"wall s":>8} {"peak RSS MB":>12}')
        for name, cmd in runs.items():
            wall, rss = measure(cmd)
            results[name] = {'wall_s': wall, 'peak_rss_mb': rss}
            print(f'{name:<34} {wall:8.2f} {rss:12.1f}')
        base = results['rosbags Reader, every message']
        for name in ('bd-log info', 'bd_ros LogReader, every message'):
            r = results[name]
            print(f'{name} / rosbags: time {r["wall_s"] / base["wall_s"]:.2f}, '
                  f'memory {r["peak_rss_mb"] / base["peak_rss_mb"]:.2f}')
        print(json.dumps({'size_gb': size / 1e9, 'messages': n, 'results': results}))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
