"""Run a command where ROS is not importable: rclpy and every ROS message package blocked.

:func:`run` starts a console entry point of the package (or any command) in a subprocess whose
``sitecustomize`` puts a meta-path finder first on ``sys.meta_path``: importing any of
:data:`BLOCKED` (or anything below it, or any ``rosidl*`` module) raises ``ImportError``, as on a
machine without ROS. ``AMENT_PREFIX_PATH`` is unset too, so no ``.msg`` file is found through it.

Usage::

    proc = ros_free.run(tmp_path, 'bd-log', 'info', str(log))
    assert proc.returncode == 0, proc.stderr
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent

#: Top-level modules that cannot be imported in :func:`run`'s processes (and ``rosidl*``).
BLOCKED = ('rclpy', 'builtin_interfaces', 'std_msgs', 'geometry_msgs', 'nav_msgs',
           'rosgraph_msgs', 'diagnostic_msgs', 'visualization_msgs', 'std_srvs',
           'rcl_interfaces', 'sensor_msgs', 'unique_identifier_msgs', 'type_description_interfaces',
           'service_msgs', 'action_msgs', 'rpyutils', 'ament_index_python')

_SITECUSTOMIZE = '''\
import sys

BLOCKED = {blocked!r}


class _BlockRos:
    """Meta-path finder that refuses ROS modules, as an environment without ROS would."""

    def find_spec(self, name, path=None, target=None):
        top = name.partition('.')[0]
        if top in BLOCKED or top.startswith('rosidl'):
            raise ModuleNotFoundError(f'No module named {{name!r}} (blocked: no ROS here)',
                                      name=name)
        return None


sys.meta_path.insert(0, _BlockRos())
'''


def environment(tmp_dir: Path) -> dict[str, str]:
    """The environment of a ROS-free child: writes ``sitecustomize.py`` into ``tmp_dir``."""
    site = Path(tmp_dir) / 'ros_free_site'
    site.mkdir(parents=True, exist_ok=True)
    (site / 'sitecustomize.py').write_text(_SITECUSTOMIZE.format(blocked=BLOCKED))
    env = dict(os.environ)
    env.pop('AMENT_PREFIX_PATH', None)
    env['PYTHONPATH'] = os.pathsep.join([str(site), str(REPO_ROOT)])
    return env


def entry_point(name: str) -> str:
    """The path of console script ``name`` of the environment running the tests."""
    return str(Path(sys.executable).with_name(name))


def run(tmp_dir: Path, command: str, *args: str, timeout: float = 120.0,
        **kwargs) -> subprocess.CompletedProcess:
    """Run console script ``command`` (or a path) with ``args`` where ROS cannot be imported.

    Returns the completed process (text ``stdout``/``stderr`` captured); ``kwargs`` go to
    :func:`subprocess.run`.
    """
    exe = command if os.sep in command else entry_point(command)
    return subprocess.run([exe, *args], env=environment(tmp_dir), cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout, **kwargs)
