"""ROS-free core of bd_ros: numpy/scipy only (never rclpy or message types).

Four rooms, each importing only the ones before it:

- :mod:`.model`: the physics (robot parameters, forcing, averaged and full models, noise);
- :mod:`.world`: robots stepped in simulated time (one robot, a cell, schedules, the tracker,
  the dynamics node's tick);
- :mod:`.control`: steering (Phi inversion, the heading controller, the ensemble planner),
  which imports the model only;
- :mod:`.loops`: closed loops of a world and a controller in one process.

The names most users need are re-exported here.
"""
from .model.angles import angle_difference, wrap_angle
from .model.averaged import (REGIMES, MeanRates, RectilinearState, averaged_rates, integrate_averaged,
                       motion_regime, rectilinear_states)
from .control.controller import ControlOutput, HeadingController
from .model.forcing import Forcing, correlations
from .model.full import FullModel
from .model.params import G_SCALE, Dimensionless, ModelValidityWarning, RobotParams, finite_number
from .world.simulator import MODELS, Prediction, Simulator
from .control.steering import Steering, SteeringBounds, SteeringSolution

__all__ = ['wrap_angle', 'angle_difference', 'Dimensionless', 'RobotParams', 'G_SCALE',
           'ModelValidityWarning', 'finite_number', 'Forcing', 'correlations',
           'averaged_rates', 'MeanRates', 'RectilinearState', 'rectilinear_states', 'REGIMES',
           'motion_regime', 'integrate_averaged', 'FullModel', 'MODELS', 'Simulator',
           'Prediction', 'Steering', 'SteeringBounds', 'SteeringSolution', 'HeadingController',
           'ControlOutput']
