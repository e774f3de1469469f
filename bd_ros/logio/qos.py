"""QoS profiles as rosbag2 stores them (version-9 form) and the rule for matching them.

A profile is a dict with lower-case policy names and ``{'sec', 'nsec'}`` durations, stored per
channel as the YAML text ``offered_qos_profiles``; ``ros2 bag play`` chooses its publishers' QoS
from it. No rclpy here: the nodes turn :func:`matching_policies` into an rclpy ``QoSProfile``.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import yaml

from bd_ros.logio.errors import LogError

__all__ = ['DURATION_INFINITE', 'default_qos_profile', 'qos_profiles_yaml',
           'parse_qos_profiles', 'matching_policies']

#: RMW_DURATION_INFINITE as rosbag2 writes it in QoS profiles.
DURATION_INFINITE = {'sec': 9223372036, 'nsec': 854775807}

# rosbag2 before version 9 stored the policies as rmw enum values: 1 is reliable for
# reliability and transient_local for durability.
_RELIABLE = ('reliable', 1)
_TRANSIENT_LOCAL = ('transient_local', 1)


def default_qos_profile(reliability: str = 'reliable', durability: str = 'volatile',
                        history: str = 'keep_last', depth: int = 10) -> dict[str, Any]:
    """A QoS profile in rosbag2's version-9 form (lower-case policy names, sec/nsec times)."""
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': dict(DURATION_INFINITE),
        'lifespan': dict(DURATION_INFINITE), 'liveliness': 'automatic',
        'liveliness_lease_duration': dict(DURATION_INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


def qos_profiles_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """``offered_qos_profiles`` text of a channel, as rosbag2 writes it (YAML list)."""
    if not profiles:
        return ''
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False,
                          sort_keys=False).strip()


def parse_qos_profiles(text: str) -> list[dict[str, Any]]:
    """Inverse of :func:`qos_profiles_yaml`; ``[]`` for empty text, ``LogError`` if malformed."""
    if not text or not text.strip():
        return []
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        raise LogError('malformed offered_qos_profiles YAML') from None
    if not isinstance(doc, list) or not all(isinstance(p, dict) for p in doc):
        raise LogError('offered_qos_profiles is not a list of profiles')
    return doc


def matching_policies(profiles: Sequence[Mapping[str, Any]]) -> tuple[str, str]:
    """``(reliability, durability)`` of an endpoint that matches every profile of ``profiles``.

    Reliable only if every profile is (a reliable subscriber does not match a best-effort
    publisher), transient-local only if every profile is and there is at least one. With no
    profile: reliable and volatile, what ``ros2 bag play`` uses for a topic without them.
    """
    reliable = all(p.get('reliability') in _RELIABLE for p in profiles)
    latched = bool(profiles) and all(p.get('durability') in _TRANSIENT_LOCAL for p in profiles)
    return ('reliable' if reliable else 'best_effort',
            'transient_local' if latched else 'volatile')
