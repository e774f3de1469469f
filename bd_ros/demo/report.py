"""What the demo shows of a scenario: a :class:`GoalResult` per goal, the table of them, the
report's plots (``bd-report``) and the verdict (:func:`print_summary`), the same for the
single-robot and the cell scenario."""
from __future__ import annotations

import math
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ['GoalResult', 'write_report', 'print_table', 'print_summary']


@dataclass
class GoalResult:
    """One row of the demo's table."""

    kind: str
    wanted: str
    reached: str
    ok: bool
    predicted_speed_um_s: float = math.nan
    measured_speed_um_s: float = math.nan
    settle_s: float = math.nan


def write_report(log_path: Path, report_dir: Path) -> subprocess.CompletedProcess:
    """``bd-report`` on the run's log: the plots in ``report_dir``."""
    return subprocess.run(['bd-report', str(log_path), '--out', str(report_dir)],
                          capture_output=True, text=True)


def print_table(results: Sequence[GoalResult]) -> None:
    """The table of goals: wanted against reached, predicted against measured speed, time."""
    head = ('goal', 'wanted', 'reached', 'speed pred. um/s', 'speed meas. um/s', 'time s', 'ok')

    def num(v, fmt):
        return '-' if math.isnan(v) else format(v, fmt)

    rows = [(r.kind, r.wanted, r.reached, num(r.predicted_speed_um_s, '.3f'),
             num(r.measured_speed_um_s, '.3f'), num(r.settle_s, '.0f'), 'yes' if r.ok else 'NO')
            for r in results]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = '  '.join('{:<%d}' % w for w in widths)
    print()
    print(line.format(*head))
    print(line.format(*('-' * w for w in widths)))
    for r in rows:
        print(line.format(*r))
    print()


def print_summary(results: Sequence[GoalResult], log_path: Path, report_dir: Path,
                  report: subprocess.CompletedProcess, exit_codes: Mapping[str, int],
                  failed: str = 'DEMO FAILED: {missed} goal(s) missed',
                  passed: str = 'demo passed: all {total} goals reached') -> int:
    """Print the table, the log and plot paths and the verdict; return the exit status (1 if a
    goal was missed, a node exited badly or the report failed).

    The verdict is ``failed`` or ``passed``, formatted with ``missed`` (goals missed) and
    ``total`` (goals)."""
    bad_exit = {n: c for n, c in exit_codes.items() if c not in (0, -signal.SIGINT)}
    print_table(results)
    print(f'log:     {log_path}')
    if report.returncode == 0:
        for png in sorted(report_dir.glob('*.png')):
            print(f'plot:    {png}')
    else:
        print(f'report failed: {report.stderr.strip().splitlines()[-1:]}')
    missed = [r for r in results if not r.ok]
    if bad_exit:
        print(f'nodes exited badly: {bad_exit}')
    if missed or bad_exit or report.returncode != 0:
        print(failed.format(missed=len(missed), total=len(results)))
        return 1
    print(passed.format(missed=len(missed), total=len(results)))
    return 0
