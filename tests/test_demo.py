"""The quick start's main job, end to end: real node processes, DDS, log and report; and the
verdict and the node processes' lifetime on their own."""
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from ros_helpers import Proc, domain_id_lease, ros_env, wait_for_output


def test_demo_reaches_every_goal_and_writes_log_and_plots(tmp_path):
    demo = ['bd-demo', '--out', str(tmp_path / 'run'), '--quiet']
    with domain_id_lease() as dom, domain_id_lease() as dom2, \
            Proc(demo, env=ros_env(dom)) as proc:
        # The README's log commands run on the single-robot scenario's log while the demo goes
        # on with the cell (its log and report are complete once its verdict is printed).
        wait_for_output(proc, 'demo passed', timeout=400, stream='stdout')
        _readme_log_commands_run_on(tmp_path / 'run' / 'log', ros_env(dom2))
        assert proc.wait(400) == 0, proc.describe()
        out = proc.stdout
    assert 'demo passed: all 4 goals reached' in out
    assert out.count(' yes') >= 4
    assert (tmp_path / 'run' / 'log' / 'metadata.yaml').is_file()
    plots = sorted(p.name for p in (tmp_path / 'run' / 'report').glob('*.png'))
    assert plots == ['forcing.png', 'heading.png', 'trajectory.png']
    for name in plots:
        assert f'plot:    {tmp_path / "run" / "report" / name}' in out


#: The console scripts of the README's log examples that need no ROS graph: run through their
#: ``main`` in this process (the same code, no interpreter start-up and imports per command).
_IN_PROCESS = {'bd-report': 'bd_ros.cli.report', 'bd-log': 'bd_ros.cli.log',
               'bd-sim': 'bd_ros.cli.sim'}
#: Log seconds the README's replay example republishes: the log's last ones (its
#: ``--start-offset`` skips the rest). At the example's ``--rate 100`` the whole demo log took
#: half a minute of publishing; the replay's timing and content are judged on whole logs in
#: tests/test_replay_node.py, and every other example here reads the whole log.
REPLAY_LAST_S = 30.0


def _log_duration_s(log) -> float:
    import yaml
    meta = yaml.safe_load((log / 'metadata.yaml').read_text())
    return meta['rosbag2_bagfile_information']['duration']['nanoseconds'] * 1e-9


def _readme_log_commands_run_on(log, env):
    """The README's log examples (all but the ros2 ones) work on a real run's log."""
    import importlib
    import re
    import shlex
    from pathlib import Path

    from ros_helpers import main_in_process

    readme = (Path(__file__).resolve().parent.parent / 'README.md').read_text()
    block = re.search(r'Logs \(the demo writes one.*?```bash\n(.*?)```', readme, re.S).group(1)
    cmds = [line.split('#')[0].strip() for line in block.splitlines()]
    cmds = [c for c in cmds if c and not c.startswith(('ros2 ',))]
    assert {c.split()[0] for c in cmds} >= {'bd-report', 'bd-log', 'replay_node', 'bd-sim'}
    for cmd in cmds:
        args = [str(log) if a == 'runs/my_run' else
                str(log) + '_report' if a == 'runs/my_run_report' else a
                for a in shlex.split(cmd)]
        if args[0] in _IN_PROCESS:
            main = importlib.import_module(_IN_PROCESS[args[0]]).main
            res = main_in_process(main, *args)
        else:
            if args[0] == 'replay_node':
                offset = max(0.0, _log_duration_s(log) - REPLAY_LAST_S)
                args += ['--start-offset', f'{offset:.3f}']
            res = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f'{cmd}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}'


def test_summary_fails_when_a_goal_is_missed_or_a_node_exits_badly(tmp_path, capsys):
    from bd_ros.demo import GoalResult, print_summary

    report = subprocess.CompletedProcess([], 0, '', '')
    reached = GoalResult('course', '60.0 deg', '60.00 deg', True, 0.655, 0.655, 44.0)
    missed = GoalResult('goal point', '(1, 2) um', '30.0 um away, not stopped', False,
                        settle_s=1500.0)
    clean = {'heading_controller_node': 0, 'dynamics_node': -signal.SIGINT, 'recorder_node': 0}
    assert print_summary([reached, reached], tmp_path / 'log', tmp_path, report, clean) == 0
    assert 'demo passed: all 2 goals reached' in capsys.readouterr().out
    assert print_summary([reached, missed], tmp_path / 'log', tmp_path, report, clean) == 1
    out = capsys.readouterr().out
    assert 'DEMO FAILED: 1 goal(s) missed' in out and ' NO' in out
    crashed = dict(clean, heading_controller_node=1)
    assert print_summary([reached], tmp_path / 'log', tmp_path, report, crashed) == 1
    assert "nodes exited badly: {'heading_controller_node': 1}" in capsys.readouterr().out


def test_node_processes_stop_every_node_and_close_their_files(tmp_path):
    from bd_ros.demo import NodeProcesses

    fds_before = len(os.listdir('/proc/self/fd'))
    # The sleeper takes SIGINT's default action as the nodes do (rclpy and the recorder set
    # their own handlers): a plain `sleep` would inherit an ignored SIGINT from a test run
    # started in the background of a non-interactive shell.
    # The quitter exits once the sleeper is ready for the SIGINT that stopping brings.
    ready = tmp_path / 'ready'
    sleeper = [sys.executable, '-c', 'import pathlib, signal, sys, time; '
               'signal.signal(signal.SIGINT, signal.SIG_DFL); '
               'pathlib.Path(sys.argv[1]).write_text("1"); time.sleep(60)', str(ready)]
    quitter = ['sh', '-c', f'while [ ! -s {ready} ]; do sleep 0.02; done; echo bye; exit 3']
    nodes = NodeProcesses({'sleeper': sleeper, 'quitter': quitter}, tmp_path, os.environ)
    with pytest.raises(RuntimeError, match='quitter exited with status 3; see .*quitter.out'):
        with nodes:
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                nodes.check()
                time.sleep(0.05)
    assert nodes.exit_codes == {'sleeper': -signal.SIGINT, 'quitter': 3}
    assert (tmp_path / 'quitter.out').read_text() == 'bye\n'
    assert len(os.listdir('/proc/self/fd')) == fds_before


def test_the_cell_scenario_reports_the_closest_approach_of_its_robots():
    """Over every poses message received, the closest two robots came (and a pair closer than
    its rest length named): here q passes p at 1 mm, robots 1.5 mm long."""
    from bd_ros.demo.cell import closest_approach_text

    far = [(0.0, 0.0), (4e-3, 0.0), (1.5e-3, 3.46e-3)]
    near = [(0.0, 0.0), (1e-3, 0.0), (1.5e-3, 3.46e-3)]
    samples = {2_000_000_000: near, 1_000_000_000: far, 3_000_000_000: far}
    text = closest_approach_text(['p', 'q', 'r'], [1.5e-3] * 3, samples)
    assert text == ('closest approach of two robots: 1.00 mm (p q at 2 s); closer than their '
                    'rest length: p q')
    assert closest_approach_text(['p', 'q', 'r'], [1.5e-3] * 3, {0: far}) == (
        f'closest approach of two robots: {math.hypot(1.5e-3, 3.46e-3) * 1e3:.2f} mm (p r at 0 s)')
