"""The demo's nodes as child processes: the configuration they read, their environment, and
:class:`NodeProcesses`, which starts and stops them."""
from __future__ import annotations

import os
import random
import signal
import subprocess
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ['find_config', 'ros_environment', 'NodeProcesses']


def find_config(name: str = 'bd_ros.yaml') -> Path:
    """The installed ``share/bd_ros/config`` file, else the source tree's."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        p = Path(get_package_share_directory('bd_ros')) / 'config' / name
        if p.is_file():
            return p
    except (PackageNotFoundError, OSError):  # no ament index (a pip install, no AMENT_PREFIX_PATH)
        pass
    p = Path(__file__).resolve().parents[2] / 'config' / name
    if not p.is_file():
        raise FileNotFoundError(f'cannot find config/{name}')
    return p


def ros_environment() -> dict[str, str]:
    """The nodes' environment: a random ``ROS_DOMAIN_ID`` and localhost discovery unless set.
    The same two values go into this process's environment, for the demo's own node."""
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    return env


class NodeProcesses:
    """The demo's nodes as child processes, started and stopped as a context manager.

    Entering starts each command of ``commands`` (name -> argv) in their order, each in its own
    session with stdout and stderr in ``<out_dir>/<name>.out``. Leaving stops them in the
    reverse order (SIGINT, then SIGKILL after ``stop_timeout_s``), closes every output file and
    fills :attr:`exit_codes`.

    Attributes
    ----------
    exit_codes : dict
        Exit status of each node started, once the context has been left (``-N``: signal N).
    """

    def __init__(self, commands: Mapping[str, Sequence[str]], out_dir: Path,
                 env: Mapping[str, str], stop_timeout_s: float = 10.0):
        self._commands = {name: list(cmd) for name, cmd in commands.items()}
        self._out_dir = Path(out_dir)
        self._env = dict(env)
        self._stop_timeout_s = stop_timeout_s
        self._procs: dict[str, subprocess.Popen] = {}
        self._files = []
        self.exit_codes: dict[str, int] = {}

    def output_path(self, name: str) -> Path:
        """Where node ``name`` writes its output."""
        return self._out_dir / f'{name}.out'

    def __enter__(self) -> NodeProcesses:
        try:
            for name, cmd in self._commands.items():
                f = open(self.output_path(name), 'w')
                self._files.append(f)
                self._procs[name] = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                                     env=self._env, start_new_session=True)
        except BaseException:
            self._stop_all()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stop_all()

    def check(self) -> None:
        """Raise ``RuntimeError`` naming the first node that has exited (and its output file)."""
        for name, p in self._procs.items():
            if p.poll() is not None:
                raise RuntimeError(f'{name} exited with status {p.returncode}; see '
                                   f'{self.output_path(name)}')

    def _stop_all(self) -> None:
        try:
            for name in reversed(list(self._procs)):
                self.exit_codes[name] = self._stop(self._procs[name])
        finally:
            for f in self._files:
                f.close()
            self._files.clear()

    def _stop(self, proc: subprocess.Popen) -> int:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(self._stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode
