"""rclpy QoS profiles <-> rosbag2's stored form, and the QoS that matches recorded publishers.

The rule itself (reliable only if every publisher is, transient-local likewise) is
:func:`bd_ros.logio.matching_policies`, on rosbag2's dicts; this module applies it to rclpy.
"""
from __future__ import annotations

from typing import Mapping, Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bd_ros import logio

__all__ = ['qos_profile_to_dict', 'matching_qos', 'FORCING_APPLIED_QOS', 'STREAM_QOS']

#: ``forcing_applied``: every message delivered (reliable), and the latest ones kept for late
#: subscribers (a recorder started after the dynamics node still learns the forcing in
#: force). The depth covers the few that one tick can apply (command, reset, timeout, a
#: schedule's switches) with room to spare.
FORCING_APPLIED_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Topics with a message every tick or control update (the state outputs pose, twist, odom,
#: tracked_pose and poses; the controllers' forcing_schedule and status): reliable keep-last,
#: as ROS's default, but deep. A reliable keep-last writer drops its oldest unacknowledged
#: message once its history is full, so with the usual depth of 10 a subscriber that stalls for
#: a few ticks (a recorder on a loaded machine, at the 500 ticks a second that high real-time
#: factors run) loses messages; and a message a reader missed on the transport is sent again
#: only after the reader answers the writer's next heartbeat (every 3 s by Fast DDS's default).
#: 2000 keeps 4 s of ticks at the default ``max_tick_rate_hz``; subscribers' QoS matches it
#: whatever their own depth.
STREAM_QOS = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# RMW_DURATION_INFINITE in ns, as rclpy reports an unset deadline, lifespan or lease.
_INFINITE_NS = 9223372036854775807


def _duration_dict(duration) -> dict[str, int]:
    ns = int(duration.nanoseconds)
    if ns >= _INFINITE_NS or ns < 0:
        return dict(logio.DURATION_INFINITE)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_to_dict(qos: QoSProfile) -> dict:
    """An rclpy ``QoSProfile`` in rosbag2's version-9 form (see logio.default_qos_profile)."""
    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def matching_qos(profiles: Sequence[Mapping], depth: int) -> QoSProfile:
    """Keep-last ``depth`` QoS matching every profile (rosbag2 dicts), by
    :func:`bd_ros.logio.matching_policies`."""
    reliability, durability = logio.matching_policies(profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL
                                  if durability == 'transient_local'
                                  else DurabilityPolicy.VOLATILE))
