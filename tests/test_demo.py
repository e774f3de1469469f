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
