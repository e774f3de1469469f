"""Message definitions as rosbag2 stores them: ``ros2msg`` schema text, header stamps.

A schema is the root ``.msg`` text followed by every message it depends on (depth first, each
once), each after a line of 80 ``=`` and a line ``MSG: pkg/Type``: the form rosbag2 writes and
every MCAP reader needs (``shared/ros-notes.md``, "MCAP that every reader accepts"). The texts
come from the installed ``.msg`` files, so writing needs the message packages' ``share``
directories but not rclpy; reading never needs them (the log holds its schemas).
"""
from __future__ import annotations

import os
import re
import struct
import sys
from functools import lru_cache
from pathlib import Path
from typing import Sequence

__all__ = ['message_definition', 'has_header', 'header_stamp_ns', 'split_type',
           'DEFINITION_DELIMITER']

#: The line between the root definition and each dependency in a ``ros2msg`` schema.
DEFINITION_DELIMITER = '=' * 80

_PRIMITIVES = {'bool', 'byte', 'char', 'octet', 'int8', 'uint8', 'int16', 'uint16', 'int32',
               'uint32', 'int64', 'uint64', 'float32', 'float64', 'string', 'wstring'}
_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[(?:<=)?\d*\])?$')
_CONST_RE = re.compile(r'^\s*[A-Za-z_][A-Za-z0-9_]*\s*=')


def split_type(type_name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``; ``ValueError`` otherwise."""
    parts = type_name.strip().split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        parts = [parts[0], parts[2]]
    if len(parts) != 2 or not all(parts):
        raise ValueError(f'type_name: expected pkg/msg/Type, got {type_name!r}')
    return parts[0], parts[1]


def _dependencies(text: str, pkg: str) -> list[str]:
    """The message types (``pkg/Type``) of the fields of one ``.msg`` text, in field order."""
    out = []
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        tokens = line.split(None, 1)
        if len(tokens) < 2:
            raise ValueError(f'malformed field line {raw!r}')
        type_token, rest = tokens
        if _CONST_RE.match(rest):
            continue
        m = _TYPE_RE.match(type_token)
        if not m:
            raise ValueError(f'malformed field type {type_token!r}')
        base = m.group(1)
        if base in _PRIMITIVES:
            continue
        if base == 'Header':
            out.append('std_msgs/Header')
        elif '/' not in base:
            out.append(f'{pkg}/{base}')
        else:
            out.append('/'.join(split_type(base)))
    return out


def _share_dirs(search_paths: Sequence[str] | None) -> list[Path]:
    if search_paths is not None:
        return [Path(p) for p in search_paths]
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    if Path('/opt/ros').is_dir():
        prefixes += sorted(str(p) for p in Path('/opt/ros').glob('*'))
    seen, out = set(), []
    for p in prefixes:
        share = Path(p) / 'share'
        if share not in seen:
            seen.add(share)
            out.append(share)
    return out


@lru_cache(maxsize=256)
def _find_msg_text(pkg: str, name: str, search_paths: tuple[str, ...] | None) -> str:
    dirs = _share_dirs(search_paths)
    for share in dirs:
        path = share / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    raise LookupError(f'no {pkg}/msg/{name}.msg under {", ".join(str(d) for d in dirs)}')


def message_definition(type_name: str, search_paths: Sequence[str] | None = None) -> str:
    """Full ``ros2msg`` schema text of ``type_name`` from the installed ``.msg`` files.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).
    search_paths : sequence of str, optional
        ``share`` directories to look in; default: ``<prefix>/share`` of every prefix in
        ``AMENT_PREFIX_PATH``, of ``sys.prefix`` and of ``/opt/ros/*``.

    Returns
    -------
    str
        The root definition, then each dependency after :data:`DEFINITION_DELIMITER` and
        ``MSG: pkg/Type``.

    Raises
    ------
    LookupError
        When a ``.msg`` file (the root's or a dependency's) is not installed.
    ValueError
        When ``type_name`` or a definition is malformed.
    """
    key = tuple(search_paths) if search_paths is not None else None
    pkg, name = split_type(type_name)
    root = _find_msg_text(pkg, name, key)
    texts: dict[str, str] = {}

    def visit(text: str, owner_pkg: str) -> None:
        for dep in _dependencies(text, owner_pkg):
            if dep not in texts:
                dpkg, dname = dep.split('/')
                texts[dep] = _find_msg_text(dpkg, dname, key)
                visit(texts[dep], dpkg)

    visit(root, pkg)
    parts = [root] + [f'MSG: {d}\n{t}' for d, t in texts.items()]
    return ('\n' + DEFINITION_DELIMITER + '\n').join(parts)


def has_header(definition: str) -> bool:
    """Whether a message's first field is a ``std_msgs/Header`` (its stamp is then readable)."""
    for raw in definition.split(DEFINITION_DELIMITER, 1)[0].splitlines():
        line = raw.split('#', 1)[0].strip()
        if line:
            return line.split()[0] in ('std_msgs/Header', 'std_msgs/msg/Header', 'Header')
    return False


def header_stamp_ns(data: bytes) -> int | None:
    """Stamp (ns) of the leading ``std_msgs/Header`` of a CDR message, ``None`` if too short.

    The stamp is the first field after the 4-byte encapsulation header: ``int32 sec`` and
    ``uint32 nanosec`` in the byte order that header names.
    """
    if len(data) < 12:
        return None
    endian = '<' if data[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nanosec
