"""The quick start's main job, end to end: real node processes, DDS, log and report."""
import subprocess

from ros_helpers import domain_id_lease, ros_env


def test_demo_reaches_every_goal_and_writes_log_and_plots(tmp_path):
    with domain_id_lease() as dom:
        res = subprocess.run(['bd-demo', '--out', str(tmp_path / 'run'), '--quiet'],
                             env=ros_env(dom), capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'demo passed: all 4 goals reached' in res.stdout
    assert res.stdout.count(' yes') >= 4
    assert (tmp_path / 'run' / 'log' / 'metadata.yaml').is_file()
    plots = sorted(p.name for p in (tmp_path / 'run' / 'report').glob('*.png'))
    assert plots == ['forcing.png', 'heading.png', 'trajectory.png']
    for name in plots:
        assert f'plot:    {tmp_path / "run" / "report" / name}' in res.stdout
    with domain_id_lease() as dom:
        _readme_log_commands_run_on(tmp_path / 'run' / 'log', ros_env(dom))


def _readme_log_commands_run_on(log, env):
    """The README's log examples (all but the ros2 ones) work on a real run's log."""
    import re
    import shlex
    from pathlib import Path

    readme = (Path(__file__).resolve().parent.parent / 'README.md').read_text()
    block = re.search(r'Logs \(the demo writes one.*?```bash\n(.*?)```', readme, re.S).group(1)
    cmds = [line.split('#')[0].strip() for line in block.splitlines()]
    cmds = [c for c in cmds if c and not c.startswith(('ros2 ',))]
    assert {c.split()[0] for c in cmds} >= {'bd-report', 'bd-log', 'replay_node', 'bd-sim'}
    for cmd in cmds:
        args = [str(log) if a == 'runs/my_run' else
                str(log) + '_report' if a == 'runs/my_run_report' else a
                for a in shlex.split(cmd)]
        res = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f'{cmd}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}'
