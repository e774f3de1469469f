"""Benchmark of the live view's cost to the simulation (the dynamics node with ``foxglove_port``).

``python bench/bench_view.py [--duration 5] [--repeats 2] [--json OUT]``

Cases, in the same run, each a ``dynamics_node`` process at 50 Hz (``bench_cell.cell_yaml``:
markers off, diagnostics at 1 Hz) for one robot and for a 100-robot cell (``robot_topics:
false``):

* ``off``: ``foxglove_port`` 0 (the default);
* ``view``: the view on, with a Foxglove client (this process, ``tests/foxglove_client.py``)
  subscribed to every channel of it and decoding nothing, as the app would be connected.

The cases alternate (off, view, off, view, ... ``--repeats`` times) so that a change of load on
the machine falls on both. The probe of ``bench_cell`` counts the ticks received on
``pose``/``poses`` and psutil measures the node's CPU (user + system, % of one core) over
``--duration`` s after a warm-up. Printed: per case the mean CPU, the ticks received and the
client's frames per second, and the ratio view / off.

Then, in-process, the view's own cost per frame (:meth:`FoxgloveView.show` with a client
subscribed), for 1 and 100 robots: the part of the ratio that is the view's code.
Run from the repository root with the ROS environment of the README (``AMENT_PREFIX_PATH``).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'tests'))
sys.path.insert(0, str(REPO / 'bench'))

RATE_HZ = 50.0
TOPICS = ('/scene', '/tf', '/state')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Viewer(threading.Thread):
    """A Foxglove client subscribed to every channel, counting message frames."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port, self.frames, self.stop = port, 0, threading.Event()
        self.ready = threading.Event()
        self.error: Exception | None = None

    def run(self):
        from foxglove_client import FoxgloveClient
        try:
            with FoxgloveClient(self.port, timeout=60.0) as c:
                c.wait_channels(TOPICS, timeout=60.0)
                c.subscribe(TOPICS)
                self.ready.set()
                while not self.stop.is_set():
                    try:
                        frame = c.ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):
                        self.frames += 1
        except Exception as exc:  # noqa: BLE001 - reported by the case
            self.error = exc
            self.ready.set()


def measure(label: str, n: int, view: bool, duration: float, tmp: Path) -> dict:
    from bench_cell import cell_yaml
    from ros_helpers import domain_id_lease, ros_env
    params = tmp / f'{label.replace(" ", "_")}.yaml'
    cell_yaml(n, RATE_HZ, False, params)
    exe = shutil.which('dynamics_node') or str(Path(sys.executable).parent / 'dynamics_node')
    out = tmp / 'probe.json'
    port = free_port() if view else 0
    viewer = None
    with domain_id_lease() as domain:
        env = ros_env(domain)
        node = subprocess.Popen([exe, '--ros-args', '--params-file', str(params), '-p',
                                 f'foxglove_port:={port}'], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            if view:
                viewer = Viewer(port)
                viewer.start()
                viewer.ready.wait(60.0)
                if viewer.error is not None:
                    raise RuntimeError(f'{label}: the viewer failed: {viewer.error}')
            frames0, t0 = (viewer.frames if viewer else 0), time.monotonic()
            probe = subprocess.run(
                [sys.executable, str(REPO / 'bench' / 'bench_cell.py'), '--probe',
                 'poses' if n else 'pose', str(node.pid), str(duration), str(out)],
                env=env, timeout=600)
            if probe.returncode:
                raise RuntimeError(f'{label}: the probe failed')
            frames_hz = ((viewer.frames - frames0) / (time.monotonic() - t0)) if viewer else 0.0
        finally:
            if viewer is not None:
                viewer.stop.set()
                viewer.join(5.0)
            node.send_signal(signal.SIGINT)
            try:
                node.wait(30)
            except subprocess.TimeoutExpired:
                node.kill()
    r = json.loads(out.read_text())
    r.update(label=label, robots=max(n, 1), view=view, client_frames_hz=frames_hz)
    return r


def view_cost_per_frame(n: int, frames: int = 200) -> float:
    """Wall time [us] of one :meth:`FoxgloveView.show` of ``n`` robots, a client subscribed
    (trails included at their once-a-second rate)."""
    from bd_ros import config
    from bd_ros.core.world.ticker import DynamicsTicker
    from bd_ros.view.foxglove_server import FoxgloveView
    from bd_ros.view.scene import looks_of, snapshot_of
    with tempfile.TemporaryDirectory() as d:
        from bench_cell import cell_yaml
        path = Path(d) / 'cell.yaml'
        cell_yaml(n if n > 1 else 0, RATE_HZ, False, path)
        values = config.load_params_file(str(path))
    ticker = DynamicsTicker(values)
    with FoxgloveView(looks_of(ticker.sim), port=0, rate_hz=1000.0) as view:
        viewer = Viewer(view.port)
        viewer.start()
        viewer.ready.wait(30.0)
        while not view._scene.has_sinks():
            time.sleep(0.01)
        total = 0.0
        for k in range(1, frames + 1):
            ticker.tick(k * 20_000_000)
            snap = snapshot_of(ticker.sim, ticker.state_ns)
            # Frames 50 ms apart on the view's own clock: trails once a second, as live.
            t = time.perf_counter()
            view.show(snap, wall_ns=k * 50_000_000)
            total += time.perf_counter() - t
        viewer.stop.set()
        viewer.join(5.0)
    return 1e6 * total / frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=5.0, help='measured window [s]')
    ap.add_argument('--repeats', type=int, default=2, help='off/view pairs per size')
    ap.add_argument('--json', help='write the results here too')
    args = ap.parse_args(argv)
    if not os.environ.get('AMENT_PREFIX_PATH'):
        print('bench_view: set up the ROS environment first (README)', file=sys.stderr)
        return 2
    results = []
    with tempfile.TemporaryDirectory() as d:
        for n, name in ((0, 'one robot'), (100, 'cell 100')):
            for k in range(args.repeats):
                for view in (False, True):
                    label = f'{name} {"view" if view else "off"}'
                    r = measure(label, n, view, args.duration, Path(d))
                    results.append(r)
                    print(f'  measured {label} ({k + 1}/{args.repeats}): '
                          f'{r["cpu_percent"]:.1f}% CPU, {r["received_hz"]:.1f} ticks/s, '
                          f'{r["client_frames_hz"]:.1f} view messages/s', file=sys.stderr,
                          flush=True)
    print(f'dynamics_node at {RATE_HZ:g} Hz, CPU in % of one core (mean of {args.repeats}), '
          f'with and without the live view (a client subscribed to every channel):')
    print(f'{"case":>12} {"off CPU":>8} {"view CPU":>9} {"ratio":>6} {"ticks/s off":>12} '
          f'{"ticks/s view":>13} {"view msgs/s":>12}')
    summary = []
    for name in ('one robot', 'cell 100'):
        off = [r for r in results if r['label'] == f'{name} off']
        on = [r for r in results if r['label'] == f'{name} view']
        mean = lambda rs, k: sum(r[k] for r in rs) / len(rs)   # noqa: E731
        row = {'case': name, 'off_cpu_percent': mean(off, 'cpu_percent'),
               'view_cpu_percent': mean(on, 'cpu_percent'),
               'off_ticks_hz': mean(off, 'received_hz'), 'view_ticks_hz': mean(on, 'received_hz'),
               'view_messages_hz': mean(on, 'client_frames_hz')}
        row['ratio'] = row['view_cpu_percent'] / row['off_cpu_percent']
        summary.append(row)
        print(f'{name:>12} {row["off_cpu_percent"]:>7.1f}% {row["view_cpu_percent"]:>8.1f}% '
              f'{row["ratio"]:>5.2f}x {row["off_ticks_hz"]:>12.1f} {row["view_ticks_hz"]:>13.1f} '
              f'{row["view_messages_hz"]:>12.1f}')
    costs = {n: view_cost_per_frame(n) for n in (1, 100)}
    for n, us in costs.items():
        print(f'the view\'s own cost, {n} robot(s): {us:.0f} us a frame, '
              f'{us * 20 / 1e4:.2f}% of one core at 20 frames/s')
    if args.json:
        Path(args.json).write_text(json.dumps({'cases': results, 'summary': summary,
                                               'us_per_frame': costs}, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
