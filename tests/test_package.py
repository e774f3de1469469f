"""The package as ROS tools see it: a colcon build, the ``ros2 run`` contract, package.xml, a
ROS-free core and log tools, numba as an optional extra, and the rules its source keeps.

``ros2 run <pkg> <exe>`` (ros2cli is not installed here) finds the package prefix in the ament
index of ``AMENT_PREFIX_PATH`` and runs ``<prefix>/lib/<pkg>/<exe>``; launch files and nodes find
their YAML under ``share/<pkg>/config``. So the package is built with colcon into a temporary
workspace and exactly those paths are checked, then each console script is run with ``--help``
against the built package (not the editable install of the repository).
"""
from __future__ import annotations

import ast
import io
import json
import os
import shutil
import signal
import subprocess
import re
import sys
import textwrap
import tokenize
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
PKG = 'bd_ros'
BUILD_TIMEOUT = 300
HELP_TIMEOUT = 20     # --help must answer at once; a node that starts instead hangs

#: What the nodes import at run time: exec depends of package.xml.
REQUIRED_EXEC_DEPENDS = {'rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'visualization_msgs',
                         'diagnostic_msgs', 'rosgraph_msgs', 'std_srvs', 'trajectory_msgs',
                         'builtin_interfaces', 'python3-numpy',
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


# --------------------------------------------------------------------- no ROS below the nodes
#: Modules that must work where ROS is not installed: the core, and the log tools (``bd-log``,
#: ``bd-report`` and the log library they read through). Packages are walked whole.
ROS_FREE_ROOTS = ('bd_ros.core', 'bd_ros.logio', 'bd_ros.cli.log', 'bd_ros.cli.report')

_ROS_FREE_IMPORT = textwrap.dedent('''\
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
    imported, pulled = [], {}
    for root in sys.argv[1:]:
        names = [root]
        module = importlib.import_module(root)
        if hasattr(module, '__path__'):
            names += sorted(m.name for m in pkgutil.walk_packages(module.__path__, root + '.'))
        for n in names:
            before = set(ros_modules())
            importlib.import_module(n)
            imported.append(n)
            new = sorted(set(ros_modules()) - before)
            if new:
                pulled[n] = new
    after_all = ros_modules()
    # Control: the same check does see ROS once it is imported.
    import rclpy, std_msgs.msg  # noqa: E401
    after_ros = ros_modules()
    print(json.dumps({'modules': imported, 'at_start': at_start, 'pulled': pulled,
                      'after_all': after_all, 'after_ros': after_ros}))
    ''')


def test_core_and_log_tools_import_no_ros():
    r = subprocess.run([sys.executable, '-c', _ROS_FREE_IMPORT, *ROS_FREE_ROOTS],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.splitlines()[-1])
    for m in ('core.model.params', 'core.model.forcing', 'core.model.averaged',
              'core.model.full', 'core.world.simulator', 'cli.log', 'cli.report'):
        assert f'bd_ros.{m}' in d['modules']
    assert 'bd_ros.logio' in d['modules']
    assert d['at_start'] == []
    assert d['pulled'] == {}, f'modules that import ROS when imported: {d["pulled"]}'
    assert d['after_all'] == []
    assert 'rclpy' in d['after_ros'] and 'std_msgs' in d['after_ros']


# --------------------------------------------------------------------- rules of the source
#: A tracker reference: "issue 3", "issues 3 and 4", "issue #3", "#12", "gh-12", "ticket 5".
TRACKER_REFERENCE = re.compile(
    r'\b(?:issues?|tickets?|pull requests?|PRs?)\s*#?\d+|(?<![\w&#/])#\d+\b|\bgh-\d+',
    re.IGNORECASE)


def comments_and_docstrings(path: Path) -> list[tuple[int, str]]:
    """``(line, text)`` of every comment and every module, class and function docstring."""
    source = path.read_text()
    out = [(tok.start[0], tok.string.lstrip('#'))
           for tok in tokenize.generate_tokens(io.StringIO(source).readline)
           if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                first = body[0].value
                for k, text in enumerate(first.value.splitlines()):
                    out.append((first.lineno + k, text))
    return out


def test_tracker_reference_search_sees_comments_and_docstrings_only(tmp_path):
    """The pattern finds the forms a reader would take for a tracker reference, and not the
    document sections, colours and counts the package's comments do hold; the search covers
    every comment and docstring, and no other string."""
    for text in ('pose and odometry out (issue 3).', 'see Issues 3 and 4', 'issue #12',
                 'fixed in #12', '(gh-7)', 'ticket 5'):
        assert TRACKER_REFERENCE.search(text), text
    for text in ('physics.md section 3', "colour '#1f77b4'", '12 stages', 'item 4 of the list',
                 'an issue with 3 robots', 'x#2'):
        assert not TRACKER_REFERENCE.search(text), text
    src = tmp_path / 'example.py'
    src.write_text(textwrap.dedent('''\
        """Module (issue 1)."""
        X = 1  # comment (issue 2)
        #: doc comment (issue 3)
        class C:
            """Class,
            second line (issue 4)."""
            def f(self):
                """Method (issue 5)."""
                return 'a string (issue 6)'
        '''))
    hits = {line: text for line, text in comments_and_docstrings(src)
            if TRACKER_REFERENCE.search(text)}
    assert sorted(hits) == [1, 2, 3, 6, 8], hits


def test_no_tracker_issue_numbers_in_comments_or_docstrings():
    """Comments explain the code to someone holding only the repository: no tracker numbers."""
    found = [f'{path.relative_to(REPO)}:{line}: {text.strip()}'
             for path in sorted((REPO / PKG).rglob('*.py'))
             for line, text in comments_and_docstrings(path) if TRACKER_REFERENCE.search(text)]
    assert not found, 'tracker references in comments or docstrings:\n' + '\n'.join(found)


# --------------------------------------------------------------------- numba: an optional extra
_FULL_MODEL_RUN = textwrap.dedent('''\
    import json, sys
    if sys.argv[1] == 'without':
        sys.modules['numba'] = None          # "import numba" now raises ImportError
    from bd_ros.core import Dimensionless, Forcing, FullModel
    from bd_ros.core.model import _kernels
    p = Dimensionless(robot_type='spring', R1=1.3, R2=0.7, delta=0.05, eps=0.1, alpha=1.0, k=0.2)
    fm = FullModel(p, Forcing.elliptic(1.0, 0.4))
    state = fm.simulate(fm.initial_state(phi=0.3), [4 * 3.141592653589793])[-1]
    print(json.dumps({'numba': _kernels.HAVE_NUMBA, 'numba_loaded': 'numba' in sys.modules
                      and sys.modules['numba'] is not None, 'state': state.tolist()}))
    ''')


def test_numba_is_the_optional_extra_fast_and_the_full_model_runs_without_it():
    tree = ast.parse((REPO / 'setup.py').read_text())
    kw = {k.arg: ast.literal_eval(k.value) for node in ast.walk(tree)
          if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup'
          for k in node.keywords if k.arg in ('install_requires', 'extras_require')}
    assert not [r for r in kw['install_requires'] if 'numba' in r.lower()]
    assert [r for r in kw['extras_require']['fast'] if r.lower().startswith('numba')]
    root = ET.parse(REPO / 'package.xml').getroot()
    assert not [e.text for e in root.iter() if e.tag.endswith('depend') and
                'numba' in (e.text or '')], 'numba is optional: no rosdep dependency on it'
    runs = {}
    for mode in ('with', 'without'):
        r = subprocess.run([sys.executable, '-c', _FULL_MODEL_RUN, mode], capture_output=True,
                           text=True, timeout=300, cwd=REPO)
        assert r.returncode == 0, f'{mode} numba:\n{r.stderr[-3000:]}'
        runs[mode] = json.loads(r.stdout.splitlines()[-1])
    assert runs['without']['numba'] is False and not runs['without']['numba_loaded']
    assert runs['with']['numba'] == runs['with']['numba_loaded']
    # Two forcing periods at rtol 1e-10: the same steps, so the same state to rounding.
    np.testing.assert_allclose(runs['without']['state'], runs['with']['state'], rtol=1e-9,
                               atol=1e-12)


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
    # wheels on a real ROS install.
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


# --------------------------------------------------------------------- extras
_WITHOUT = """
import sys
for name in sys.argv[1].split(','):
    sys.modules[name] = None            # as if the package were not installed
from bd_ros.cli.{tool} import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize('tool, blocked, args, extra', [
    ('sweep', 'pyarrow,pyarrow.parquet', ['docs/sweep_steering.yaml', '--out', '{tmp}/s'],
     'sweep'),
    ('report', 'matplotlib', ['{tmp}/ens.json', '--out', '{tmp}/r'], 'plots'),
])
def test_a_missing_extra_is_a_one_line_error_naming_it(tmp_path, tool, blocked, args, extra):
    """The plots and the sweeps are extras of setup.py: without them the tool says which
    extra to install, in one line, and exits 2 (bad set-up, not a crash)."""
    if tool == 'report':
        ens = subprocess.run([sys.executable, '-m', 'bd_ros.cli.sim', '--config',
                              'config/small_robot.yaml', '--temperature', '293', '--runs', '4',
                              '--duration', '5', '--json'], capture_output=True, text=True,
                             cwd=REPO, timeout=120)
        assert ens.returncode == 0, ens.stderr
        (tmp_path / 'ens.json').write_text(ens.stdout)
    r = subprocess.run([sys.executable, '-c', _WITHOUT.format(tool=tool), blocked,
                        *[a.format(tmp=tmp_path) for a in args]], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f'of the extra bd_ros[{extra}]: pip install "bd_ros[{extra}]"' in r.stderr
    assert 'Traceback' not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_the_core_nodes_and_log_tools_need_no_extra():
    """install_requires holds what the core, the nodes and the log tools import; the rest is
    in extras, all of which the quick start installs."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    kw = {k.arg: ast.literal_eval(k.value) for node in ast.walk(tree)
          if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup'
          for k in node.keywords if k.arg in ('install_requires', 'extras_require')}
    base = ' '.join(kw['install_requires'])
    for name in ('matplotlib', 'pyarrow', 'dask', 'gymnasium', 'foxglove'):
        assert name not in base
    quick = (REPO / 'quickstart.sh').read_text()
    m = re.search(r'-e "\.\[([a-z,]+)\]"', quick)
    assert m and set(m.group(1).split(',')) == set(kw['extras_require'])
