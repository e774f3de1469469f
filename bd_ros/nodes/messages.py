"""The Python class of a ROS message type named as a string (``pkg/msg/Type``).

The recorder subscribes and the replay publishes by type name read from the graph or a log; this
is the one place that turns such a name into the installed class.
"""
from __future__ import annotations

import importlib

__all__ = ['message_class']


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``.

    Raises
    ------
    ValueError
        When ``type_name`` is not of the form ``pkg/msg/Type``.
    ImportError
        When the package or the type is not installed.
    """
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'type_name: expected pkg/msg/Type, got {type_name!r}')
    pkg, sub, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), name)
    except AttributeError:
        raise ImportError(f'{pkg}.{sub} has no {name}') from None
