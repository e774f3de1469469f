"""Decoding CDR messages into plain Python values, from the schema stored in the log.

The decoder is ``mcap-ros2-support``'s, built from the channel's own ``ros2msg`` schema text, so
no message package is needed. Its messages become nested dicts (field names as in the ``.msg``),
lists, numbers, ``str`` and, for ``uint8``/``byte`` arrays, ``bytes``.
"""
from __future__ import annotations

import contextlib
import io
from types import SimpleNamespace
from typing import Any, Callable

from bd_ros.logio.errors import LogError

__all__ = ['message_decoder', 'to_plain']


def to_plain(value: Any) -> Any:
    """A decoded message (``mcap_ros2`` objects) as nested dicts and lists."""
    if isinstance(value, SimpleNamespace):
        return {name: to_plain(getattr(value, name)) for name in type(value).__slots__}
    if isinstance(value, list):
        return [to_plain(v) for v in value]
    return value


class _Bounded(bytes):
    """Message bytes whose slices past the end raise ``IndexError``.

    The decoder reads strings and byte arrays as slices of the message; a length damaged to
    point past the end would otherwise give a shorter value silently.
    """

    __slots__ = ()

    def __getitem__(self, key):
        if isinstance(key, slice) and key.stop is not None and key.stop > len(self):
            raise IndexError('field runs past the message')
        return bytes.__getitem__(self, key)


# The first two bytes of a CDR message: 0 and the encapsulation kind (plain CDR or parameter
# list, big or little endian).
_ENCAPSULATIONS = (0, 1, 2, 3)


def message_decoder(schema_name: str, schema_encoding: str, schema_data: bytes,
                    message_encoding: str) -> Callable[[bytes], dict]:
    """A function decoding one message's bytes into a dict.

    Raises
    ------
    LogError
        When the encodings are not ``cdr``/``ros2msg`` or the schema does not parse. The
        returned function raises :class:`LogError` when bytes do not fit the schema.
    """
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    if message_encoding != 'cdr' or schema_encoding != 'ros2msg':
        raise LogError(f'cannot decode {message_encoding or "-"}/{schema_encoding or "-"} '
                       f'messages')
    schema = Schema(id=1, name=schema_name, encoding=schema_encoding, data=schema_data)
    try:
        # The schema parser prints the offending line to stderr before raising: the error
        # below is the one line the user sees.
        with contextlib.redirect_stderr(io.StringIO()):
            decode = DecoderFactory().decoder_for(message_encoding, schema)
    except Exception as exc:  # the schema parser's errors have no common base
        raise LogError(f'bad schema {schema_name!r}: {type(exc).__name__}') from None
    if decode is None:
        raise LogError(f'bad schema {schema_name!r}')

    def decoded(data: bytes) -> dict:
        if len(data) < 4 or data[0] != 0 or data[1] not in _ENCAPSULATIONS:
            raise LogError('not a CDR message (bad encapsulation header)')
        try:
            return to_plain(decode(_Bounded(data)))
        except Exception:  # struct, unicode, index and value errors of a bad payload
            raise LogError('message does not match its schema') from None
    return decoded
