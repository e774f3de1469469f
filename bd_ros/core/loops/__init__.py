"""Closed loops in one process, without ROS: the world of :mod:`bd_ros.core.world` driven by a
controller of :mod:`bd_ros.core.control` (:mod:`.tracked_loop`: one robot on a tracked pose;
:mod:`.ensemble_loop`: a cell steered by the ensemble planner in schedules, sent by the rules
of :mod:`.cell_controller`).

The top floor of the core: it imports the model, the world and the control.
"""
