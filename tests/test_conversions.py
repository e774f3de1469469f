"""bd_ros.conversions: messages <-> core types (no ROS graph needed, no rclpy.init)."""
from __future__ import annotations

import math

import numpy as np
import pytest


from geometry_msgs.msg import Quaternion  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.config import DYNAMICS_PARAMS, validate_values  # noqa: E402
from bd_ros.core.world.limits import ForcingLimits  # noqa: E402
from bd_ros.core.world.ticker import DynamicsTicker  # noqa: E402
from bd_ros.core.model.params import RobotParams  # noqa: E402
from bd_ros.core.world.simulator import Simulator  # noqa: E402

ANGLES = [0.0, 0.3, -0.3, 1.5, -1.5, 3.0, -3.0, math.pi, -math.pi + 1e-12, 2.5, 7.0, -7.0]


@pytest.mark.parametrize('yaw', ANGLES)
def test_yaw_quaternion_round_trip(yaw):
    q = conv.yaw_to_msg(yaw)
    assert q.x == q.y == 0.0
    assert math.isclose(q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-15)
    back = conv.yaw_from_msg(q)
    assert -math.pi < back <= math.pi
    assert abs(math.remainder(back - yaw, 2 * math.pi)) < 1e-14


def test_quaternion_to_yaw_accepts_unnormalised_and_rejects_bad():
    q = conv.yaw_to_msg(0.7)
    big = Quaternion(x=0.0, y=0.0, z=3 * q.z, w=3 * q.w)
    assert conv.yaw_from_msg(big) == pytest.approx(0.7, abs=1e-14)
    with pytest.raises(conv.InputError, match='zero quaternion'):
        conv.yaw_from_msg(Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
    with pytest.raises(conv.InputError, match='non-finite'):
        conv.yaw_from_msg(Quaternion(x=0.0, y=0.0, z=math.nan, w=1.0))


def test_yaw_of_a_tilted_orientation_is_its_heading():
    # 90 deg yaw then a roll: the heading (projection of body x) is still 90 deg.
    s = math.sqrt(0.5)
    yaw = Quaternion(x=0.0, y=0.0, z=s, w=s)
    roll = Quaternion(x=math.sin(0.2), y=0.0, z=0.0, w=math.cos(0.2))
    # Hamilton product yaw * roll
    q = Quaternion(
        w=yaw.w * roll.w - yaw.x * roll.x - yaw.y * roll.y - yaw.z * roll.z,
        x=yaw.w * roll.x + yaw.x * roll.w + yaw.y * roll.z - yaw.z * roll.y,
        y=yaw.w * roll.y - yaw.x * roll.z + yaw.y * roll.w + yaw.z * roll.x,
        z=yaw.w * roll.z + yaw.x * roll.y - yaw.y * roll.x + yaw.z * roll.w)
    assert conv.yaw_from_msg(q) == pytest.approx(math.pi / 2, abs=1e-12)


def test_stamps_round_trip_exactly():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_797_169_326_442_989_477):
        st = conv.stamp_to_msg(ns)
        assert conv.stamp_from_msg(st) == ns
        assert 0 <= st.nanosec < 1_000_000_000


def test_pose_twist_odometry_builders():
    pose, twist = (1e-5, -2e-5, 2.0), (3e-7, -4e-7, 0.01)
    ps = conv.pose_stamped_to_msg(pose, 12_500_000_000, 'odom')
    assert ps.header.frame_id == 'odom'
    assert (ps.header.stamp.sec, ps.header.stamp.nanosec) == (12, 500_000_000)
    assert conv.pose_stamped_from_msg(ps, 'odom') == pytest.approx(pose, abs=1e-15)
    ts = conv.twist_stamped_to_msg(twist, ps.header.stamp, 'base_link')
    assert ts.header.frame_id == 'base_link'
    assert conv.twist_stamped_from_msg(ts) == twist
    od = conv.odometry_to_msg(pose, twist, ps.header.stamp, 'odom', 'base_link')
    assert (od.header.frame_id, od.child_frame_id) == ('odom', 'base_link')
    od_pose, od_twist = conv.odometry_from_msg(od, 'odom')
    assert od_pose == pytest.approx(pose, abs=1e-15) and od_twist == twist
    assert od.pose.pose == ps.pose


def test_forcing_applied_round_trip():
    msg = conv.forcing_applied_to_msg(7_000_000_123, (100.0, -40.0, 9.5e-6), 'odom')
    assert msg.header.frame_id == 'odom'
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (100.0, -40.0, 9.5e-6)
    assert conv.forcing_applied_from_msg(msg) == (7_000_000_123, (100.0, -40.0, 9.5e-6))


def _initialpose(x, y, yaw, frame='odom'):
    return conv.initialpose_to_msg((x, y, yaw), 0, frame)


def test_initialpose_checks_frame_and_finiteness():
    assert conv.initialpose_from_msg(_initialpose(1.0, 2.0, 0.5), 'odom') == \
        pytest.approx((1.0, 2.0, 0.5))
    with pytest.raises(conv.InputError, match="frame 'map', expected 'odom'"):
        conv.initialpose_from_msg(_initialpose(1.0, 2.0, 0.5, 'map'), 'odom')
    with pytest.raises(conv.InputError, match='position must be finite'):
        conv.initialpose_from_msg(_initialpose(math.inf, 2.0, 0.5), 'odom')
    bad = _initialpose(0.0, 0.0, 0.0)
    bad.pose.pose.orientation.w = math.nan
    with pytest.raises(conv.InputError, match='orientation'):
        conv.initialpose_from_msg(bad, 'odom')


LIMITS = ForcingLimits(max_amplitude_m_s2=500.0, max_third=1e-3)


@pytest.mark.parametrize('data, match', [
    ([1.0, 2.0], 'must have 3 values.*got 2'),
    ([1.0, 2.0, 3e-6, 4.0], 'got 4'),
    ([], 'got 0'),
    ([math.nan, 2.0, 3e-6], 'forcing a is nan'),
    ([1.0, math.inf, 3e-6], 'forcing b is inf'),
    ([1.0, 2.0, -math.inf], 'forcing stiffness is -inf'),
    ([1.0, 2.0, -1e-6], 'stiffness = -1e-06 N/m is negative'),
    ([501.0, 2.0, 3e-6], 'forcing a = 501 m/s\\^2 exceeds max_amplitude_m_s2 = 500'),
    ([1.0, -600.0, 3e-6], 'forcing b = -600 m/s\\^2 exceeds'),
    ([1.0, 2.0, 2e-3], 'stiffness = 0.002 N/m exceeds the maximum 0.001 N/m'),
])
def test_forcing_rejections_say_what_was_wrong(data, match):
    with pytest.raises(conv.InputError, match=match):
        conv.forcing_from_msg(Float64MultiArray(data=data), LIMITS)


def test_forcing_round_trip_and_rod_limits():
    msg = conv.forcing_to_msg(100.0, -40.0, 2e-6)
    assert conv.forcing_from_msg(msg, LIMITS) == (100.0, -40.0, 2e-6)
    rod = ForcingLimits.from_values({'robot_type': 'rod', 'max_amplitude_m_s2': 10.0,
                                          'max_rod_amplitude_m': 1e-4,
                                          'max_stiffness_n_m': 1.0})
    with pytest.raises(conv.InputError, match='rod amplitude = 0.0002 m exceeds'):
        conv.forcing_from_msg(Float64MultiArray(data=[1.0, 1.0, 2e-4]), rod)


def test_markers_show_the_simulators_spheres():
    robot = RobotParams()
    sim = Simulator(robot, forcing=(100.0, 40.0, None), pose=(1e-4, -2e-4, 0.8))
    arr = conv.dumbbell_to_msg(sim.sphere_centres(), (robot.radius1_m, robot.radius2_m),
                                5_000_000_000, 'odom')
    spheres = [m for m in arr.markers if m.type == Marker.SPHERE]
    links = [m for m in arr.markers if m.type == Marker.LINE_LIST]
    assert len(spheres) == 2 and len(links) == 1
    assert len({(m.ns, m.id) for m in arr.markers}) == 3
    (c1, c2) = sim.sphere_centres()
    for m, r, c in zip(spheres, (robot.radius1_m, robot.radius2_m), (c1, c2)):
        assert m.scale.x == m.scale.y == m.scale.z == pytest.approx(2 * r)
        assert (m.pose.position.x, m.pose.position.y) == pytest.approx(c, abs=1e-18)
        assert m.header.frame_id == 'odom'
    # The axis points from sphere 2 to sphere 1 along the heading, rest length apart.
    dx, dy = c1[0] - c2[0], c1[1] - c2[1]
    assert math.hypot(dx, dy) == pytest.approx(robot.rest_length_m, rel=1e-12)
    assert math.atan2(dy, dx) == pytest.approx(0.8, abs=1e-12)
    # The link joins the two sphere surfaces.
    p0, p1 = links[0].points
    assert math.hypot(p0.x - c2[0], p0.y - c2[1]) == pytest.approx(robot.radius2_m)
    assert math.hypot(p1.x - c1[0], p1.y - c1[1]) == pytest.approx(robot.radius1_m)


def test_diagnostic_values_carry_the_prediction_exactly():
    """The dynamics node's status values parse back to the core's prediction exactly."""
    values = validate_values(DYNAMICS_PARAMS, {'forcing_a_m_s2': 200.0, 'forcing_b_m_s2': 80.0})
    ticker = DynamicsTicker(values)
    for _ in range(3):
        ticker.reject('forcing: bad')
    status = conv.diagnostic_status_to_msg('dyn', 'ok', 'fine', ticker.diagnostic_values())
    kv = {k.key: k.value for k in status.values}
    stable = Simulator(RobotParams(), forcing=(200.0, 80.0, None)).prediction().stable_states[0]
    assert kv['regime'] == 'straight'
    assert float(kv['stable_heading_rad']) == stable.heading_rad
    assert float(kv['predicted_speed_m_s']) == stable.speed_m_s
    assert kv['rejected_commands'] == '3' and kv['valid'] == 'true'
    rotating = DynamicsTicker(dict(values, forcing_a_m_s2=100.0, forcing_b_m_s2=100.0))
    kv = rotating.diagnostic_values()
    assert kv['regime'] == 'rotating' and math.isnan(kv['stable_heading_rad'])


def test_path_is_in_the_given_frame():
    poses = [conv.pose_stamped_to_msg((i * 1e-6, 0.0, 0.0), i, 'odom') for i in range(5)]
    path = conv.path_to_msg(poses, 10, 'odom')
    assert path.header.frame_id == 'odom' and len(path.poses) == 5


def test_wrap_angle_lies_in_minus_pi_pi_and_scalars_wrap_as_arrays_do():
    """``(-pi, pi]`` also at odd multiples of pi, where the arithmetic rounds a hair past
    either end; a Python float wraps to the same bits as the same value in an array."""
    from bd_ros.core.model.angles import wrap_angle
    xs = np.concatenate([np.random.default_rng(0).uniform(-1e3, 1e3, 10_000),
                         np.arange(-51, 52) * math.pi])
    wrapped = wrap_angle(xs)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    assert np.array_equal(wrapped, [wrap_angle(float(x)) for x in xs])
    assert np.allclose(np.cos(wrapped), np.cos(xs), atol=1e-9)
    assert np.allclose(np.sin(wrapped), np.sin(xs), atol=1e-9)
    assert wrap_angle(-math.pi) == math.pi and isinstance(wrap_angle(3), float)
