"""ROS-free core of bd_ros: numpy/scipy only (never rclpy or message types).

Modules: :mod:`params` (SI robot <-> the paper's groups), :mod:`forcing` (harmonics and
correlations), :mod:`averaged` (averaged rates, rectilinear states), :mod:`full` (direct
simulation), :mod:`steering` (Phi inversion), :mod:`simulator` (one robot stepped in SI time).
"""
from .averaged import (MeanRates, RectilinearState, averaged_rates, integrate_averaged,
                       rectilinear_states, regime, wrap_angle)
from .forcing import Forcing, correlations
from .full import FullModel
from .params import G_SCALE, Dimensionless, ModelValidityWarning, RobotParams
from .simulator import Prediction, Simulator
from .steering import HeadingController, Steering, SteeringBounds, SteeringSolution

__all__ = ['Dimensionless', 'RobotParams', 'G_SCALE', 'ModelValidityWarning', 'Forcing',
           'correlations', 'averaged_rates', 'MeanRates', 'RectilinearState',
           'rectilinear_states', 'regime', 'integrate_averaged', 'wrap_angle', 'FullModel',
           'Simulator', 'Prediction', 'Steering', 'SteeringBounds', 'SteeringSolution',
           'HeadingController']
