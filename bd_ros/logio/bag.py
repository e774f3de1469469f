"""The rosbag2 bag directory: ``metadata.yaml`` (version 9) beside one ``.mcap`` file.

``ros2 bag info/play`` and ``rosbags.rosbag2.Reader(dir)`` open the directory; a bare ``.mcap``
is a log too. :func:`resolve_log_path` accepts either.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from bd_ros.logio.errors import LogError

__all__ = ['resolve_log_path', 'bag_metadata', 'write_bag_metadata']


def resolve_log_path(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(mcap_file, bag_dir or None)`` of a log given as a bag directory or an ``.mcap``.

    Raises :class:`LogError` for a missing path or a directory without exactly one ``.mcap``.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise LogError(f'{p}: no such file or directory')
    if not p.is_dir():
        return p, None
    names: list[str] = []
    meta = p / 'metadata.yaml'
    if meta.is_file():
        try:
            doc = yaml.safe_load(meta.read_text(encoding='utf-8'))
            names = list(doc['rosbag2_bagfile_information']['relative_file_paths'])
        except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError, OSError):
            names = []
    if not names:
        names = sorted(f.name for f in p.glob('*.mcap'))
    if not names:
        raise LogError(f'{p}: bag directory has no .mcap file')
    if len(names) > 1:
        raise LogError(f'{p}: bags split into several files are not supported')
    f = p / Path(str(names[0])).name
    if not f.is_file():
        raise LogError(f'{p}: {f.name} listed in metadata.yaml is missing')
    return f, p


def bag_metadata(mcap_name: str, topics: Sequence[Mapping[str, Any]], start_ns: int,
                 duration_ns: int) -> dict[str, Any]:
    """The ``metadata.yaml`` document (version 9) of a one-file MCAP bag.

    ``topics``: dicts with ``name``, ``type``, ``offered_qos_profiles`` (list of dicts),
    ``type_description_hash`` and ``message_count``.
    """
    count = sum(int(t['message_count']) for t in topics)
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration_ns)},
        'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': t['name'], 'type': t['type'], 'serialization_format': 'cdr',
                'offered_qos_profiles': list(t['offered_qos_profiles']),
                'type_description_hash': t.get('type_description_hash', ''),
            },
            'message_count': int(t['message_count']),
        } for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [mcap_name],
        'files': [{
            'path': mcap_name,
            'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
            'duration': {'nanoseconds': int(duration_ns)},
            'message_count': count,
        }],
        'custom_data': {},
        'ros_distro': os.environ.get('ROS_DISTRO', 'jazzy'),
    }}


def write_bag_metadata(bag_dir: Path, info: Mapping[str, Any]) -> None:
    """Write ``metadata.yaml`` into ``bag_dir`` atomically (a temporary file, then a rename)."""
    tmp = bag_dir / 'metadata.yaml.tmp'
    tmp.write_text(yaml.safe_dump(dict(info), sort_keys=False), encoding='utf-8')
    tmp.replace(bag_dir / 'metadata.yaml')
