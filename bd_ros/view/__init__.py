"""The live view of the robots: the scene as arrays (:mod:`bd_ros.view.scene`), served to the
Foxglove app (:mod:`bd_ros.view.foxglove_server`, extra ``bd_ros[view]``) and drawn to PNG
(:mod:`bd_ros.view.picture`).

ROS-free: the nodes feed it through :mod:`bd_ros.nodes.view_glue`, ``bd-sim`` directly.
The server module imports ``foxglove-sdk`` only when a view is created, so importing this
package never needs it.
"""
from bd_ros.view.scene import (RobotLook, SceneState, Snapshot, Trails, forcing_ellipse,
                               looks_of, snapshot_of)

__all__ = ['RobotLook', 'SceneState', 'Snapshot', 'Trails', 'forcing_ellipse', 'looks_of',
           'snapshot_of']
