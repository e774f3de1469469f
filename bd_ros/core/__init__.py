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
from importlib import import_module

#: Where each re-exported name lives. They are imported on first use (PEP 562), so that a
#: process importing one room (a node importing the world) does not import the others and
#: their scipy subpackages, which are slow to import.
_EXPORTS = {
    '.model.angles': ('angle_difference', 'wrap_angle'),
    '.model.averaged': ('REGIMES', 'MeanRates', 'RectilinearState', 'averaged_rates',
                        'integrate_averaged', 'motion_regime', 'rectilinear_states'),
    '.control.controller': ('ControlOutput', 'HeadingController'),
    '.model.forcing': ('Forcing', 'correlations'),
    '.model.full': ('FullModel',),
    '.model.params': ('G_SCALE', 'Dimensionless', 'ModelValidityWarning', 'RobotParams',
                      'finite_number'),
    '.world.simulator': ('MODELS', 'Prediction', 'Simulator'),
    '.control.steering': ('Steering', 'SteeringBounds', 'SteeringSolution'),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(import_module(_WHERE[name], __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))


__all__ = ['wrap_angle', 'angle_difference', 'Dimensionless', 'RobotParams', 'G_SCALE',
           'ModelValidityWarning', 'finite_number', 'Forcing', 'correlations',
           'averaged_rates', 'MeanRates', 'RectilinearState', 'rectilinear_states', 'REGIMES',
           'motion_regime', 'integrate_averaged', 'FullModel', 'MODELS', 'Simulator',
           'Prediction', 'Steering', 'SteeringBounds', 'SteeringSolution', 'HeadingController',
           'ControlOutput']
