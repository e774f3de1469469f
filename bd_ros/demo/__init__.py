"""The end-to-end demo (``bd-demo``, the quick start's main job), one idea per module:

- :mod:`~bd_ros.demo.processes`: the nodes as child processes (:class:`NodeProcesses`), their
  environment and the shipped configuration files;
- :mod:`~bd_ros.demo.client`: the demo's own ROS nodes, which send the goals and read what the
  nodes publish;
- :mod:`~bd_ros.demo.robot`: the single-robot scenario (three courses, then a goal point) and
  its measurements;
- :mod:`~bd_ros.demo.cell`: the cell scenario (three robots to the corners of a triangle);
- :mod:`~bd_ros.demo.report`: each goal's :class:`GoalResult`, the table, the report's plots
  and the verdict;
- :mod:`~bd_ros.demo.run`: ``bd-demo``'s flags and :func:`main`, which runs both scenarios.

Importing this package needs no ROS: :func:`main` loads the scenarios (and rclpy) when called.
"""
from __future__ import annotations

from bd_ros.demo.processes import NodeProcesses, find_config, ros_environment
from bd_ros.demo.report import GoalResult, print_summary, print_table, write_report

__all__ = ['main', 'NodeProcesses', 'find_config', 'ros_environment', 'GoalResult',
           'print_summary', 'print_table', 'write_report']


def main(argv=None) -> int:
    """``bd-demo`` (:func:`bd_ros.demo.run.main`)."""
    from bd_ros.demo.run import main as run_main
    return run_main(argv)
