"""Gymnasium environments of the dumbbell micro-robot (the optional extra ``bd_ros[gym]``).

Importing this package registers:

* ``bd_ros/Robot-v0``: one robot to a goal point or onto a course
  (:class:`~bd_ros.gym.robot_env.RobotEnv`);
* ``bd_ros/Cell-v0``: N robots of one fluid cell, one shared forcing, independent goals
  (:class:`~bd_ros.gym.cell_env.CellEnv`);

and ``gymnasium.make_vec('bd_ros/Cell-v0', num_envs, vectorization_mode='vector_entry_point')``
gives the batched :class:`~bd_ros.gym.vector_env.CellVectorEnv`. Spaces, scaling, reward and
seeding: docs/gym.md.
"""
try:
    import gymnasium
except ImportError as exc:          # pragma: no cover - depends on the install
    raise ImportError('bd_ros.gym needs gymnasium: pip install bd_ros[gym] (or '
                      'pip install -e ".[gym]" in the checkout)') from exc

from .cell_env import CellEnv
from .policies import PlannerPolicy, RandomPolicy, make_reference_planner
from .robot_env import RobotEnv
from .scenario import Scenario
from .vector_env import CellVectorEnv

__all__ = ['RobotEnv', 'CellEnv', 'CellVectorEnv', 'PlannerPolicy', 'RandomPolicy',
           'make_reference_planner', 'Scenario']

if 'bd_ros/Robot-v0' not in gymnasium.registry:
    gymnasium.register('bd_ros/Robot-v0', entry_point='bd_ros.gym.robot_env:RobotEnv')
if 'bd_ros/Cell-v0' not in gymnasium.registry:
    gymnasium.register('bd_ros/Cell-v0', entry_point='bd_ros.gym.cell_env:CellEnv',
                       vector_entry_point='bd_ros.gym.vector_env:CellVectorEnv')
