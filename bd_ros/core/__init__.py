"""ROS-free core of bd_ros: numpy/scipy only (never rclpy or message types).

Modules: :mod:`angles` (the angle convention), :mod:`params` (SI robot <-> the paper's groups),
:mod:`forcing` (harmonics and correlations), :mod:`averaged` (averaged rates, rectilinear
states, the regime), :mod:`full` (direct simulation), :mod:`simulator` (one robot stepped in SI
time), :mod:`steering` (Phi inversion: goal -> forcing), :mod:`controller` (closed-loop heading
controller).
"""
from .angles import angle_difference, wrap_angle
from .averaged import (REGIMES, MeanRates, RectilinearState, averaged_rates, integrate_averaged,
                       motion_regime, rectilinear_states)
from .controller import ControlOutput, HeadingController
from .forcing import Forcing, correlations
from .full import FullModel
from .params import G_SCALE, Dimensionless, ModelValidityWarning, RobotParams, finite_number
from .simulator import MODELS, Prediction, Simulator
from .steering import Steering, SteeringBounds, SteeringSolution

__all__ = ['wrap_angle', 'angle_difference', 'Dimensionless', 'RobotParams', 'G_SCALE',
           'ModelValidityWarning', 'finite_number', 'Forcing', 'correlations',
           'averaged_rates', 'MeanRates', 'RectilinearState', 'rectilinear_states', 'REGIMES',
           'motion_regime', 'integrate_averaged', 'FullModel', 'MODELS', 'Simulator',
           'Prediction', 'Steering', 'SteeringBounds', 'SteeringSolution', 'HeadingController',
           'ControlOutput']
