"""bd_ros.nodes.cdr_patch: the dynamics node's per-tick messages, patched in serialized form."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st


from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from bd_ros import conversions as conv  # noqa: E402
from bd_ros.nodes.cdr_patch import CdrPatcher, StateMessages  # noqa: E402


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(pose=st.tuples(finite, finite, st.floats(-10.0, 10.0)),
       twist=st.tuples(finite, finite, finite),
       stamp_ns=st.integers(0, 2**31 * 10**9 - 1),
       frames=st.sampled_from([('odom', 'base_link'), ('map', 'b'), ('o', 'robot_7/base'),
                               ('world_frame_long', 'x')]))
def test_serialized_state_messages_are_the_builders_messages(pose, twist, stamp_ns, frames):
    """What the dynamics node publishes each tick (bytes patched in place) deserializes to
    the messages the builders make, whatever the frame lengths (which move every later field)
    and values."""
    sm = StateMessages('odom', 'base_link')
    sm.serialized((1.0, 2.0, 0.5), (0.1, 0.2, 0.3), 5)        # patchers built for other frames
    got = sm.serialized(pose, twist, stamp_ns, *frames)
    stamp = conv.stamp_to_msg(stamp_ns)
    want = (conv.pose_stamped_to_msg(pose, stamp_ns, frames[0]),
            conv.twist_stamped_to_msg(twist, stamp, frames[1]),
            conv.odometry_to_msg(pose, twist, stamp, *frames))
    for raw, msg in zip(got, want):
        # Equal as messages and in length (CDR alignment padding is whatever was in rclpy's
        # buffer, so bytes are not compared).
        assert len(raw) == len(serialize_message(msg))
        assert deserialize_message(raw, type(msg)) == msg
    # The refilled message objects say the same.
    for obj, msg in zip(sm.fill(pose, twist, stamp_ns, *frames), want):
        assert obj == msg


def test_cdr_patcher_refuses_a_field_it_cannot_locate():
    with pytest.raises(ValueError, match='cannot locate header.stamp.sec'):
        # The same field twice: two sentinels, the first overwritten, so it is not found.
        CdrPatcher(PoseStamped(), [('header.stamp.sec', 'i'), ('header.stamp.sec', 'i')])


@settings(max_examples=40, deadline=None)
@given(poses=st.lists(st.tuples(finite, finite, st.floats(-10.0, 10.0)), max_size=6),
       stamp_ns=st.integers(0, 2**31 * 10**9 - 1),
       frame=st.sampled_from(['odom', '', 'a', 'abc', 'abcd', 'world_frame_long']))
def test_pose_array_bytes_are_the_builders_pose_array(poses, stamp_ns, frame):
    """A cell's poses written from arrays deserialize to the PoseArray the builder makes, for
    any frame length (which moves the pose block) and any number of robots; equal input,
    equal bytes."""
    import numpy as np
    from geometry_msgs.msg import PoseArray
    from bd_ros.nodes.cdr_patch import PoseArrayBytes

    writer = PoseArrayBytes(frame)
    arr = np.array(poses, dtype=float).reshape(-1, 3)
    raw = writer.serialize(arr, stamp_ns)
    got = deserialize_message(raw, PoseArray)
    ref = conv.pose_array_to_msg(poses, stamp_ns, frame)
    assert got.header == ref.header
    assert len(got.poses) == len(ref.poses)
    for g, r in zip(got.poses, ref.poses):
        assert (g.position.x, g.position.y, g.position.z) == (r.position.x, r.position.y, 0.0)
        assert (g.orientation.x, g.orientation.y) == (0.0, 0.0)
        assert g.orientation.z == pytest.approx(r.orientation.z, abs=1e-15)
        assert g.orientation.w == pytest.approx(r.orientation.w, abs=1e-15)
    assert writer.serialize(arr, stamp_ns) == raw
    back = np.array(conv.pose_array_from_msg(got, frame)).reshape(-1, 3)
    np.testing.assert_allclose(back[:, :2], arr[:, :2], rtol=0, atol=0)
    np.testing.assert_allclose(np.cos(back[:, 2] - arr[:, 2]), 1.0, rtol=0, atol=1e-12)
