"""bd_ros: the dumbbell micro-robot driven by flow oscillations, in ROS 2."""
__version__ = "0.1.0"
