"""The package as ROS tools see it: a colcon build, the ``ros2 run`` contract, package.xml, and a
ROS-free core.

``ros2 run <pkg> <exe>`` (ros2cli is not installed here) finds the package prefix in the ament
index of ``AMENT_PREFIX_PATH`` and runs ``<prefix>/lib/<pkg>/<exe>``; launch files and nodes find
their YAML under ``share/<pkg>/config``. So the package is built with colcon into a temporary
workspace and exactly those paths are checked, then each console script is run with ``--help``
against the built package (not the editable install of the repository).
"""
from __future__ import annotations

import ast
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
PKG = 'bd_ros'
BUILD_TIMEOUT = 300
HELP_TIMEOUT = 20     # --help must answer at once; a node that starts instead hangs

# Issue 2 section 1: exec depends of package.xml.
REQUIRED_EXEC_DEPENDS = {'rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'visualization_msgs',
                         'diagnostic_msgs', 'rosgraph_msgs', 'std_srvs', 'python3-numpy',
                         'python3-scipy'}


def setup_py_literals() -> dict:
    """``version`` and ``entry_points`` of setup.py, read from its syntax tree (not executed)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            out = {}
            for kw in node.keywords:
                if kw.arg in ('version', 'entry_points'):
                    out[kw.arg] = ast.literal_eval(kw.value)
            return out
    raise AssertionError('setup.py has no setup(...) call')


def console_scripts() -> dict[str, str]:
    """``{executable: 'module:function'}`` from setup.py's console_scripts."""
    scripts = setup_py_literals()['entry_points']['console_scripts']
    out = {}
    for spec in scripts:
        name, target = (s.strip() for s in spec.split('=', 1))
        out[name] = target
    return out


ENTRY_POINTS = console_scripts()


@dataclass
class Workspace:
    root: Path
    install: Path            # the install base (setup.bash lives here)
    prefix: Path             # the package's prefix (isolated layout: install/bd_ros)
    build_log: str

    @property
    def site_packages(self) -> Path:
        found = sorted(self.prefix.glob('lib/python3*/site-packages'))
        assert found, f'no site-packages under {self.prefix}/lib'
        return found[0]

    def env(self) -> dict[str, str]:
        """Environment that runs the built package: its site-packages first on the path."""
        env = dict(os.environ)
        env['PYTHONPATH'] = str(self.site_packages)
        env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(self.prefix), sys.prefix])
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['PATH'] = os.pathsep.join([str(VENV_BIN), env.get('PATH', '')])
        return env


def _copy_ignore(directory: str, names: list[str]) -> set[str]:
    skip = {'.venv', '.git', 'build', 'install', 'log', '__pycache__', '.pytest_cache',
            '.hypothesis'}
    return {n for n in names if n in skip or n.endswith('.egg-info')}


@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> Workspace:
    """``colcon build`` of a copy of the repository in a temporary workspace."""
    colcon = VENV_BIN / 'colcon'
    assert colcon.exists(), f'{colcon} missing: pip install colcon-common-extensions'
    root = tmp_path_factory.mktemp('colcon_ws')
    # A copy, not a symlink: the build must not write into the working tree.
    shutil.copytree(REPO, root / 'src' / PKG, ignore=_copy_ignore)
    env = dict(os.environ)
    env['COLCON_HOME'] = str(root / 'colcon_home')     # no user-level colcon defaults
    env['PATH'] = os.pathsep.join([str(VENV_BIN), env.get('PATH', '')])
    env.pop('PYTHONPATH', None)
    cmd = [str(colcon), '--log-base', str(root / 'log'), 'build',
           '--base-paths', str(root / 'src'), '--build-base', str(root / 'build'),
           '--install-base', str(root / 'install'), '--event-handlers', 'console_cohesion+']
    r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True,
                       timeout=BUILD_TIMEOUT)
    log = r.stdout + r.stderr
    assert r.returncode == 0, f'colcon build failed:\n{log[-5000:]}'
    return Workspace(root, root / 'install', root / 'install' / PKG, log)


def test_colcon_build_registers_the_package_in_the_ament_index(workspace):
    assert f'Finished <<< {PKG}' in workspace.build_log
    marker = workspace.prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG
    assert marker.is_file()
    assert (workspace.prefix / 'share' / PKG / 'package.xml').read_bytes() == \
        (REPO / 'package.xml').read_bytes()
    assert (workspace.install / 'setup.bash').is_file()


def test_config_yaml_installed_under_share(workspace):
    sources = sorted((REPO / 'config').glob('*.yaml'))
    assert sources, 'no config/*.yaml in the repository'
    dest = workspace.prefix / 'share' / PKG / 'config'
    for src in sources:
        installed = dest / src.name
        assert installed.is_file(), f'{src.name} not installed under {dest}'
        assert installed.read_bytes() == src.read_bytes()


def test_every_console_script_is_under_lib_pkg(workspace):
    lib = workspace.prefix / 'lib' / PKG
    missing = [n for n in ENTRY_POINTS if not (lib / n).is_file()]
    assert not missing, f'not installed under {lib}: {missing}'
    not_exec = [n for n in ENTRY_POINTS if not os.access(lib / n, os.X_OK)]
    assert not not_exec, f'not executable: {not_exec}'


@pytest.fixture(scope='module')
def help_runs(workspace) -> dict[str, subprocess.CompletedProcess]:
    """``<prefix>/lib/bd_ros/<exe> --help`` for every console script, two at a time."""
    lib = workspace.prefix / 'lib' / PKG
    env = workspace.env()
    names = [n for n in ENTRY_POINTS if (lib / n).is_file()]
    out: dict[str, subprocess.CompletedProcess] = {}
    for i in range(0, len(names), 2):
        procs = {n: subprocess.Popen([str(lib / n), '--help'], env=env, cwd=workspace.root,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
                 for n in names[i:i + 2]}
        for n, p in procs.items():
            try:
                so, se = p.communicate(timeout=HELP_TIMEOUT)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)          # a node that started: let it stop
                try:
                    so, se = p.communicate(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    so, se = p.communicate()
                se += f'\n[killed: no exit within {HELP_TIMEOUT} s of --help]'
            out[n] = subprocess.CompletedProcess(p.args, p.returncode, so, se)
    return out


def test_the_built_package_is_the_one_imported(workspace):
    # cwd outside the repository: ``python -c`` puts the cwd first on sys.path.
    r = subprocess.run([sys.executable, '-c', 'import bd_ros; print(bd_ros.__file__)'],
                       env=workspace.env(), capture_output=True, text=True, timeout=60,
                       cwd=workspace.root)
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).is_relative_to(workspace.site_packages)


@pytest.mark.parametrize('exe', list(ENTRY_POINTS))
def test_console_script_answers_help(help_runs, exe):
    assert exe in help_runs, f'{exe} is not installed under lib/{PKG}'
    r = help_runs[exe]
    assert r.returncode == 0, (f'{exe} --help ({ENTRY_POINTS[exe]}) exited with '
                               f'{r.returncode}:\n{r.stderr[-3000:]}')
    assert 'usage' in (r.stdout + r.stderr).lower(), r.stdout


_ROS2_RUN_RESOLVE = textwrap.dedent('''\
    import json, os, sys
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    pkg = sys.argv[1]
    prefix = get_package_prefix(pkg)
    lib = os.path.join(prefix, 'lib', pkg)
    # ros2run.api.get_executable_paths: executable files directly in lib/<pkg>
    exes = sorted(n for n in os.listdir(lib)
                  if os.path.isfile(os.path.join(lib, n)) and os.access(os.path.join(lib, n),
                                                                        os.X_OK))
    import bd_ros
    print(json.dumps({'prefix': prefix, 'share': get_package_share_directory(pkg),
                      'executables': exes, 'module': bd_ros.__file__}))
    ''')


def test_ros2_run_resolution_after_sourcing_setup_bash(workspace, tmp_path):
    """What ``source install/setup.bash; ros2 run bd_ros bd-sim --help`` does, step by step.
    (setup.bash is not ``set -u`` safe: sourced under ``set +u``.)"""
    script = tmp_path / 'resolve.py'
    script.write_text(_ROS2_RUN_RESOLVE)
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = sys.prefix          # the message packages of the venv
    env.pop('PYTHONPATH', None)
    env['PATH'] = os.pathsep.join([str(VENV_BIN), env.get('PATH', '')])
    bash = textwrap.dedent(f'''\
        set -eu
        set +u; source "{workspace.install}/setup.bash"; set -u
        "{sys.executable}" "{script}" {PKG}
        exe="$("{sys.executable}" -c "from ament_index_python.packages import \\
    get_package_prefix as p; print(p('{PKG}'))")/lib/{PKG}/bd-sim"
        "$exe" --help > /dev/null
        echo ran-bd-sim
        ''')
    r = subprocess.run(['bash', '-c', bash], env=env, capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    info = json.loads(lines[0])
    assert Path(info['prefix']) == workspace.prefix
    assert Path(info['share']) == workspace.prefix / 'share' / PKG
    assert set(ENTRY_POINTS) <= set(info['executables'])
    assert Path(info['module']).is_relative_to(workspace.prefix)
    assert lines[-1] == 'ran-bd-sim'


# --------------------------------------------------------------------- no ROS in the core
_CORE_IMPORT = textwrap.dedent('''\
    import importlib, json, pkgutil, sys

    def ros_modules():
        out = []
        for name in sys.modules:
            top = name.split('.')[0]
            if (top in ('rclpy', 'rpyutils', 'rosidl_runtime_py', 'rcl_interfaces',
                        'builtin_interfaces', 'ament_index_python', 'launch', 'launch_ros')
                    or top.startswith('rosidl') or top.endswith('_msgs')
                    or top.endswith('_srvs')):
                out.append(name)
        return sorted(out)

    at_start = ros_modules()
    import bd_ros.core
    names = ['bd_ros.core'] + sorted(m.name for m in pkgutil.walk_packages(
        bd_ros.core.__path__, 'bd_ros.core.'))
    for n in names:
        importlib.import_module(n)
    after_core = ros_modules()
    # Control: the same check does see ROS once it is imported.
    import rclpy, std_msgs.msg  # noqa: E401
    after_ros = ros_modules()
    print(json.dumps({'modules': names, 'at_start': at_start, 'after_core': after_core,
                      'after_ros': after_ros}))
    ''')


def test_core_is_ros_free():
    r = subprocess.run([sys.executable, '-c', _CORE_IMPORT], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.splitlines()[-1])
    for m in ('params', 'forcing', 'averaged', 'full', 'simulator'):
        assert f'bd_ros.core.{m}' in d['modules']
    assert d['at_start'] == []
    assert d['after_core'] == [], f'the core imported ROS modules: {d["after_core"]}'
    assert 'rclpy' in d['after_ros'] and 'std_msgs' in d['after_ros']


# --------------------------------------------------------------------- package.xml
def test_package_xml_is_format3_ament_python_with_the_exec_depends():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == PKG
    assert root.findtext('version') == setup_py_literals()['version']
    assert root.findtext('export/build_type') == 'ament_python'
    for tag in ('description', 'maintainer', 'license'):
        assert (root.findtext(tag) or '').strip(), f'package.xml needs <{tag}>'
    exec_depends = {e.text.strip() for e in root.findall('exec_depend')} | \
                   {e.text.strip() for e in root.findall('depend')}
    missing = REQUIRED_EXEC_DEPENDS - exec_depends
    assert not missing, f'package.xml lacks exec_depend {sorted(missing)}'
    assert any('mcap' in d for d in exec_depends), 'package.xml lacks the mcap Python library'
    # The ROS packages are exec depends of package.xml only; pip must not pull the PyPI ROS
    # wheels on a real ROS install (issue 2 section 1).
    setup_text = (REPO / 'setup.py').read_text()
    tree = ast.parse(setup_text)
    requires = next(ast.literal_eval(kw.value) for node in ast.walk(tree)
                    if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup'
                    for kw in node.keywords if kw.arg == 'install_requires')
    assert not [r for r in requires if 'rclpy' in r or r.startswith('ros-') or '_msgs' in r]


def test_ament_python_layout_files():
    assert (REPO / 'resource' / PKG).is_file()
    cfg = (REPO / 'setup.cfg').read_text()
    assert f'install_scripts=$base/lib/{PKG}' in cfg.replace(' ', '')
    assert f'script_dir=$base/lib/{PKG}' in cfg.replace(' ', '')
