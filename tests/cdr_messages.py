"""Messages for test logs without rclpy: schema texts and CDR bytes of standard ROS 2 types.

The ``ros2msg`` schema texts come from ``rosbags``' Jazzy typestore (the form rosbag2 stores:
root, then each dependency after 80 ``=`` and ``MSG: pkg/Type``); the bytes from
``mcap-ros2-support``'s encoder, which takes nested dicts (fields left out are zero, empty or
their type's zero value; the ``.msg`` defaults do not apply, so give a quaternion's ``w``).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any, Mapping

__all__ = ['definition', 'serialize', 'add_topic']


@lru_cache(maxsize=None)
def _store():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def definition(type_name: str) -> str:
    """The full ``ros2msg`` schema text of ``pkg/msg/Type``."""
    return _store().generate_msgdef(type_name, ros_version=2)[0]


@lru_cache(maxsize=None)
def _encoder(type_name: str):
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(type_name, definition(type_name))[type_name]


def serialize(type_name: str, values: Mapping[str, Any] | None = None) -> bytes:
    """CDR bytes (with the encapsulation header) of a ``type_name`` message of ``values``."""
    return bytes(_encoder(type_name)(dict(values or {})))


def add_topic(writer, topic: str, type_name: str, **kwargs) -> int:
    """``writer.add_topic`` with the schema text from the typestore (no ``.msg`` files)."""
    return writer.add_topic(topic, type_name, definition=definition(type_name), **kwargs)
