"""Ensemble steering: several spring robots to their own goals through one shared forcing.

:class:`EnsemblePlanner` chooses, each call, the forcing ``(a, b, stiffness)`` to command to a
whole cell from the measured poses, keeping a plan under a receding horizon. The method, its
assumptions and its limits are in docs/ensemble.md; one idea a module:

- :mod:`.dictionary`: the shared forcings time-shared, their families and copy patterns;
- :mod:`.cost`: the cost of a plan (and the residuals summing to it);
- :mod:`.timeshare`: candidate plans by time-sharing (non-negative least squares);
- :mod:`.approach`: candidate short random plans for the final approach;
- :mod:`.refine`: refinement of a plan through the model, rounding to control periods;
- :mod:`.planner`: the receding-horizon planner itself (keep, refine or replace the plan);
- :mod:`.status`: the feasibility report and the status;
- :mod:`.tuning`: the tuned constants (docs/ensemble.md, sec. 8).

The closed-form response they all roll plans out with is :mod:`..ensemble_response`. ROS-free:
a cell controller node wires the planner to topics.
"""
from .planner import EnsembleCommand, EnsemblePlanner
from .tuning import PlannerTuning

__all__ = ['EnsembleCommand', 'EnsemblePlanner', 'PlannerTuning']
