"""The one exception of :mod:`bd_ros.logio`."""
from __future__ import annotations

__all__ = ['LogError']


class LogError(Exception):
    """A log cannot be written, read or decoded. ``str()`` is a one-line, user-facing message."""

    def __str__(self) -> str:
        # Names read from a damaged file can hold any byte: never let one break the line.
        text = ' '.join(super().__str__().split())
        return ''.join(c if c.isprintable() else repr(c)[1:-1] for c in text)
