"""The heading controller node on the dynamics node's tracked_pose: real processes, real DDS.

The shipped robot (0.66 um/s on a 30 degree course) at room temperature, tracking noise 1 um at
30 Hz with 50 ms latency; the controller runs with ``pose_source: tracked_pose`` (it never sees the exact pose) and the shipped
goal tolerance of 5 um. The course held is the direction of the exact displacement (the client
records the dynamics node's ``pose``) over a 100 s window after the loop has settled (the
diffusive spread across it, about 1 um in 100 s, is a degree of the travel unless the guidance
corrects the position: tests/test_controller_noise.py, where the course error of a window is
measured on many windows); then a goal point 50 um ahead (ten tolerances) is reached within
goal_tolerance_m, by the true distance. The course under a cross flow of 20% of the speed is
held in-process (tests/test_controller_noise.py, fixed seeds): through real processes, with the
flow from the robot's better side, one run in six measured 1.02 degrees, so a test of it here
would be a draw.
"""
import math

from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64

from test_controller_noise import COURSE_WINDOW_SIGMA_DEG
from test_heading_controller_node import System

COURSE = math.radians(30.0)
GOAL_TOL = 5e-6            # config/bd_ros.yaml's goal_tolerance_m


def test_course_and_goal_point_on_a_tracked_pose_with_noise(tmp_path):
    ctl = dict(pose_source='tracked_pose', goal_tolerance_m=GOAL_TOL, control_rate_hz=10.0)
    dyn = dict(update_rate_hz=30.0, temperature_k=293.0, noise_seed=5,
               tracking_rate_hz=30.0, tracking_position_noise_m=1e-6,
               tracking_latency_s=0.05)
    sysm = System(tmp_path, controller=ctl, dynamics=dyn, lockstep=False)   # the tracked pose
    # comes after a schedule's end, where lockstep would stop time: paced in wall time
    try:
        st = sysm.goal('course_goal', Float64(data=COURSE),
                       lambda g: g.get('kind') == 'course' and abs(g['rad'] - COURSE) < 1e-9)
        t0 = st['stamp_s']
        sysm.run_for(t0 + 200.0)
        poses = sysm.client.pose_array(t0 + 100.0, t0 + 200.0)
        (ta, xa, ya, _), (tb, xb, yb, _) = poses[0], poses[-1]
        assert tb - ta > 95.0
        course = math.atan2(yb - ya, xb - xa)
        # One window: its bound is four times the spread of a window's course error measured
        # in process (1 degree, 2.4 of them, fails about one run in sixty); how small that
        # spread is, is judged there, over many windows.
        error = abs(math.remainder(course - COURSE, 2 * math.pi))
        assert error < math.radians(4 * COURSE_WINDOW_SIGMA_DEG), math.degrees(error)
        # A goal point 50 um (ten tolerances) ahead along the course.
        gx, gy = xb + 50e-6 * math.cos(COURSE), yb + 50e-6 * math.sin(COURSE)
        goal = PoseStamped()
        goal.header.frame_id = 'odom'
        goal.pose.position.x, goal.pose.position.y = gx, gy
        sysm.client.pub('goal_pose', goal)
        arrived = sysm.client.wait_status(lambda s: s.get('arrived'), 120.0,
                                          what='arrival at the goal point')
        t_arr = arrived['stamp_s']
        # The exact pose when it said arrived (then it stops and only diffuses).
        near = [math.hypot(x - gx, y - gy) for t, x, y, _ in
                sysm.client.pose_array(t_arr - 0.2, t_arr)]
        assert near and near[-1] <= GOAL_TOL, near
    finally:
        sysm.close()
