"""Writing a log: a rosbag2-compatible MCAP file through the ``mcap`` library's writer.

What is written is what rosbag2 writes (``shared/ros-notes.md``, "MCAP that every reader
accepts"): profile ``ros2``, ``ros2msg`` schemas named ``pkg/msg/Type``, ``cdr`` messages,
``offered_qos_profiles`` channel metadata, zstd chunks with CRCs, statistics, summary and message
indexes, and for a bag directory ``metadata.yaml`` version 9.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from bd_ros.logio.bag import bag_metadata, write_bag_metadata
from bd_ros.logio.errors import LogError
from bd_ros.logio.metadata import ROSBAG2_METADATA, encode_metadata, software_version
from bd_ros.logio.qos import parse_qos_profiles, qos_profiles_yaml
from bd_ros.logio.schemas import message_definition, split_type

__all__ = ['LogWriter']


@dataclasses.dataclass
class _ChannelInfo:
    topic: str
    type_name: str
    metadata: dict[str, str]
    count: int = 0


def _check_writable_dir(directory: Path, what: str) -> None:
    if not directory.is_dir():
        raise LogError(f'cannot write {what}: {directory} is not a directory')
    if not os.access(directory, os.W_OK | os.X_OK):
        raise LogError(f'cannot write {what}: no write permission in {directory}')


class LogWriter:
    """Writes one rosbag2-compatible MCAP log (bag directory or bare ``.mcap``).

    Everything about the output path is checked in the constructor, so an unwritable path fails
    before any data is taken. Chunks are closed, flushed and fsynced when they hold
    ``chunk_duration_s`` of log time or ``chunk_size_bytes`` of data, or when :meth:`tick` finds
    the open chunk older than ``chunk_duration_s`` of wall time: a killed recorder loses at most
    the last chunk.

    Parameters
    ----------
    path : str or Path
        The bag directory (``bag=True``; created, must not exist or be empty) or the ``.mcap``
        file (``bag=False``; must not exist unless ``overwrite``).
    bag : bool
        Write a bag directory with ``<name>_0.mcap`` and ``metadata.yaml`` (version 9).
    chunk_duration_s : float
        Longest span of one chunk, s (> 0).
    chunk_size_bytes : int
        Largest uncompressed chunk, bytes (>= 1024).
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.
    overwrite : bool
        Replace an existing ``.mcap`` (``bag=False`` only).
    library : str
        The header's ``library`` text (default: bd_ros's and mcap's versions).
    """

    def __init__(self, path: str | os.PathLike, *, bag: bool = True,
                 chunk_duration_s: float = 1.0, chunk_size_bytes: int = 4 << 20,
                 compression: str = 'zstd', overwrite: bool = False, library: str = ''):
        import mcap
        from mcap.writer import CompressionType, IndexType, Writer

        if not (chunk_duration_s > 0 and math.isfinite(chunk_duration_s)):
            raise ValueError(f'chunk_duration_s: must be > 0, got {chunk_duration_s!r}')
        if chunk_size_bytes < 1024:
            raise ValueError(f'chunk_size_bytes: must be >= 1024, got {chunk_size_bytes!r}')
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f'compression: must be zstd, lz4 or none, got {compression!r}')
        path = Path(path).expanduser()
        self.bag_dir: Path | None = None
        if bag:
            if path.exists() and (not path.is_dir() or any(path.iterdir())):
                raise LogError(f'cannot write bag {path}: it exists and is not an empty directory')
            parent = path.absolute().parent
            if not parent.exists():
                raise LogError(f'cannot write bag {path}: {parent} does not exist')
            _check_writable_dir(parent, f'bag {path}')
            try:
                path.mkdir(exist_ok=True)
            except OSError as exc:
                raise LogError(f'cannot create bag directory {path}: {exc.strerror}') from None
            self.bag_dir = path
            self.path = path / f'{path.name}_0.mcap'
        else:
            if path.suffix != '.mcap':
                path = path.with_name(path.name + '.mcap')
            if path.exists() and not overwrite:
                raise LogError(f'cannot write {path}: it exists')
            parent = path.absolute().parent
            if not parent.exists():
                raise LogError(f'cannot write {path}: {parent} does not exist')
            _check_writable_dir(parent, str(path))
            self.path = path
        try:
            self._file = open(self.path, 'wb')
        except OSError as exc:
            raise LogError(f'cannot write {self.path}: {exc.strerror}') from None
        self._mcap = Writer(self._file, chunk_size=chunk_size_bytes, compression=comp,
                            index_types=IndexType.ALL, enable_crcs=True,
                            enable_data_crcs=True)
        library = library or (f'bd_ros {software_version()}; '
                               f'mcap-python {getattr(mcap, "__version__", "")}'.strip())
        self._mcap.start(profile='ros2', library=library)
        self._chunk_ns = int(chunk_duration_s * 1e9)
        self._chunk_wall_s = chunk_duration_s
        self._chunk_first_log_ns: int | None = None
        self._chunk_opened_wall: float | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, _ChannelInfo] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self.closed = False

    # schemas and channels

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema once per name; return its id."""
        if name not in self._schemas:
            self._schemas[name] = self._mcap.register_schema(name, encoding, data)
        return self._schemas[name]

    def add_channel(self, topic: str, schema_id: int, schema_name: str,
                    metadata: Mapping[str, str] | None = None,
                    message_encoding: str = 'cdr') -> int:
        """Register a channel with raw metadata; return its id."""
        meta = dict(metadata or {})
        cid = self._mcap.register_channel(topic, message_encoding, schema_id, meta)
        self._channels[cid] = _ChannelInfo(topic, schema_name, meta)
        return cid

    def add_topic(self, topic: str, type_name: str, *, definition: str | None = None,
                  qos_profiles: Sequence[Mapping[str, Any]] = (), type_hash: str = '') -> int:
        """Register a ROS topic: schema ``pkg/msg/Type`` with its full definition, cdr channel.

        ``definition`` defaults to :func:`message_definition` of ``type_name`` (raises
        ``LookupError`` when the ``.msg`` files are not installed).
        """
        pkg, name = split_type(type_name)
        schema_name = f'{pkg}/msg/{name}'
        if definition is None:
            definition = message_definition(schema_name)
        sid = self.add_schema(schema_name, 'ros2msg', definition.encode('utf-8'))
        meta = {'offered_qos_profiles': qos_profiles_yaml(qos_profiles)}
        if type_hash:
            meta['topic_type_hash'] = type_hash
        return self.add_channel(topic, sid, schema_name, meta)

    # data

    def write(self, channel_id: int, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int | None = None) -> None:
        """Append one message (``data``: CDR bytes) with its log and publish time, ns.

        ``publish_time_ns`` defaults to the log time, ``sequence`` to the channel's count.
        """
        info = self._channels[channel_id]
        if (self._chunk_first_log_ns is not None
                and log_time_ns - self._chunk_first_log_ns >= self._chunk_ns):
            self.flush()
        if self._chunk_first_log_ns is None:
            self._chunk_first_log_ns = log_time_ns
            self._chunk_opened_wall = time.monotonic()
        info.count += 1
        self._mcap.add_message(channel_id, log_time_ns, data,
                               log_time_ns if publish_time_ns is None else publish_time_ns,
                               info.count if sequence is None else sequence)
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Store a metadata record (values that are not strings are stored as JSON)."""
        self._mcap.add_metadata(name, encode_metadata(values))
        self._file.flush()

    def tick(self) -> None:
        """Close the open chunk if it has been open ``chunk_duration_s`` of wall time."""
        if (self._chunk_opened_wall is not None
                and time.monotonic() - self._chunk_opened_wall >= self._chunk_wall_s):
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push it to the disk."""
        if self._chunk_first_log_ns is None:
            return
        self._mcap.flush()
        os.fsync(self._file.fileno())
        self._chunk_first_log_ns = None
        self._chunk_opened_wall = None

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        out: dict[str, int] = {}
        for info in self._channels.values():
            out[info.topic] = out.get(info.topic, 0) + info.count
        return out

    @property
    def start_ns(self) -> int:
        """Log time of the earliest message written, ns (0 before the first)."""
        return self._start_ns or 0

    @property
    def end_ns(self) -> int:
        """Log time of the latest message written, ns (0 before the first)."""
        return self._end_ns or 0

    def close(self) -> None:
        """Finish the file (summary, indexes, statistics) and write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        info = bag_metadata(self.path.name, self.topic_entries(), self.start_ns,
                            self.end_ns - self.start_ns)
        self._mcap.add_metadata(ROSBAG2_METADATA, {
            'serialized_metadata': yaml.safe_dump(info['rosbag2_bagfile_information'],
                                                  sort_keys=False)})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if self.bag_dir is not None:
            write_bag_metadata(self.bag_dir, info)

    def topic_entries(self) -> list[dict[str, Any]]:
        """The topics written so far, as :func:`~bd_ros.logio.bag.bag_metadata` takes them."""
        return [{'name': c.topic, 'type': c.type_name,
                 'offered_qos_profiles': _safe_qos(c.metadata.get('offered_qos_profiles', '')),
                 'type_description_hash': c.metadata.get('topic_type_hash', ''),
                 'message_count': c.count} for c in self._channels.values()]

    def __enter__(self) -> 'LogWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _safe_qos(text: str) -> list[dict[str, Any]]:
    try:
        return parse_qos_profiles(text)
    except LogError:
        return []
