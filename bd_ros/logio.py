"""MCAP logs of bd_ros runs: schemas, writing, reading, decoding and repair.

The files are what rosbag2 itself writes (``shared/ros-notes.md``, "MCAP that every reader
accepts"): profile ``ros2``; schemas named ``pkg/msg/Type`` with ``ros2msg`` text holding the root
``.msg`` and every dependency; ``cdr`` messages; ``offered_qos_profiles`` channel metadata; zstd
chunks; statistics, summary and message indexes; and, for a bag directory, ``metadata.yaml``
version 9 beside the ``.mcap``. The run's configuration is stored as MCAP metadata records named
``bd_ros.*`` (see :data:`RECORDER_METADATA`, :data:`RUN_CONFIG_PREFIX`).

No rclpy here: messages are bytes, QoS profiles are dicts in rosbag2's version-9 form, and
:class:`CdrDecoder` decodes messages from the schema text stored in the log itself, so a log can
be read, checked, repaired and reported on without ROS.

Reading is strict: a missing, empty, truncated or corrupted file raises :class:`LogError` with a
one-line message (CRCs are checked, every length is bounded by the file). :func:`repair` salvages
a truncated file (a recorder killed by SIGKILL or a power loss) into a complete one.
"""
from __future__ import annotations

import dataclasses
import heapq
import io
import json
import math
import os
import re
import struct
import sys
import time
import zlib
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import yaml

__all__ = [
    'LogError', 'LogWriter', 'LogReader', 'LogMessage', 'TopicInfo', 'CdrDecoder',
    'RepairResult', 'message_definition', 'has_header', 'header_stamp_ns', 'qos_profiles_yaml',
    'parse_qos_profiles', 'default_qos_profile', 'encode_metadata', 'decode_metadata',
    'software_version', 'repair', 'resolve_log_path', 'bag_metadata', 'RECORDER_METADATA',
    'RUN_CONFIG_PREFIX', 'DURATION_INFINITE',
]

#: Name of the metadata record with the recorder's own settings and the software version.
RECORDER_METADATA = 'bd_ros.recorder'
#: Prefix of the metadata records holding a node's parameters: ``bd_ros.run_config.<node>``.
RUN_CONFIG_PREFIX = 'bd_ros.run_config.'
#: rosbag2's own metadata record (a copy of ``metadata.yaml``), written at close.
ROSBAG2_METADATA = 'rosbag2'
#: RMW_DURATION_INFINITE as rosbag2 writes it in QoS profiles.
DURATION_INFINITE = {'sec': 9223372036, 'nsec': 854775807}

_MAGIC = b'\x89MCAP0\r\n'
_DELIMITER = '=' * 80
# Chunks larger than this are refused as corrupt: bounds memory whatever a damaged length says.
_MAX_CHUNK_BYTES = 1 << 30


class LogError(Exception):
    """A log cannot be written, read or decoded. ``str()`` is a one-line, user-facing message."""

    def __str__(self) -> str:
        # Names read from a damaged file can hold any byte: never let one break the line.
        text = super().__str__()
        return ''.join(c if c.isprintable() else repr(c)[1:-1] for c in text)


# --- message definitions -----------------------------------------------------------------------

_PRIMITIVES = {
    'bool': ('?', 1), 'byte': ('B', 1), 'char': ('B', 1), 'octet': ('B', 1),
    'int8': ('b', 1), 'uint8': ('B', 1), 'int16': ('h', 2), 'uint16': ('H', 2),
    'int32': ('i', 4), 'uint32': ('I', 4), 'int64': ('q', 8), 'uint64': ('Q', 8),
    'float32': ('f', 4), 'float64': ('d', 8),
}
_STRINGS = ('string', 'wstring')
_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_/]*)(?:<=(\d+))?(?:\[(<=)?(\d*)\])?$')
_CONST_RE = re.compile(r'^\s*[A-Za-z_][A-Za-z0-9_]*\s*=')


def _split_type(type_name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``; ``ValueError`` otherwise."""
    parts = type_name.strip().split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        parts = [parts[0], parts[2]]
    if len(parts) != 2 or not all(parts):
        raise ValueError(f'type_name: expected pkg/msg/Type, got {type_name!r}')
    return parts[0], parts[1]


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    base: str             # primitive name, 'string'/'wstring', or 'pkg/Type'
    array: int | None     # None: scalar; -1: sequence (bounded or not); n: fixed array of n


def _parse_fields(text: str, pkg: str) -> list[_Field]:
    """Fields of one ``.msg`` text (constants and comments skipped)."""
    fields = []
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
        base, _, bounded, size = m.groups()
        if '[' in type_token:
            array = -1 if (bounded or not size) else int(size)
        else:
            array = None
        if base not in _PRIMITIVES and base not in _STRINGS:
            if base == 'Header':
                base = 'std_msgs/Header'
            elif '/' not in base:
                base = f'{pkg}/{base}'
            else:
                p, t = _split_type(base)
                base = f'{p}/{t}'
        fields.append(_Field(rest.split()[0], base, array))
    return fields


def _share_dirs(search_paths: Sequence[str] | None) -> list[Path]:
    if search_paths is not None:
        return [Path(p) for p in search_paths]
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    prefixes += sorted(str(p) for p in Path('/opt/ros').glob('*')) if Path('/opt/ros').is_dir() \
        else []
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

    The root definition followed by every message it depends on (depth first, each once), each
    after a line of 80 ``=`` and a line ``MSG: pkg/Type``: the form rosbag2 writes and every MCAP
    reader needs.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).
    search_paths : sequence of str, optional
        ``share`` directories to look in; default: ``<prefix>/share`` of every prefix in
        ``AMENT_PREFIX_PATH``, of ``sys.prefix`` and of ``/opt/ros/*``.

    Raises
    ------
    LookupError
        When a ``.msg`` file (the root's or a dependency's) is not installed.
    ValueError
        When ``type_name`` or a definition is malformed.
    """
    key = tuple(search_paths) if search_paths is not None else None
    pkg, name = _split_type(type_name)
    root = _find_msg_text(pkg, name, key)
    deps: list[str] = []
    texts: dict[str, str] = {}

    def visit(text: str, owner_pkg: str) -> None:
        for field in _parse_fields(text, owner_pkg):
            if '/' in field.base and field.base not in texts:
                dpkg, dname = field.base.split('/')
                texts[field.base] = _find_msg_text(dpkg, dname, key)
                deps.append(field.base)
                visit(texts[field.base], dpkg)

    visit(root, pkg)
    parts = [root] + [f'MSG: {d}\n{texts[d]}' for d in deps]
    return ('\n' + _DELIMITER + '\n').join(parts)


def _split_definition(schema_name: str, definition: str) -> dict[str, list[_Field]]:
    """Parse a full ``ros2msg`` text into ``{'pkg/Type': fields}``; the root under its name."""
    pkg, name = _split_type(schema_name)
    blocks = re.split(r'^={80}\s*$', definition, flags=re.M)
    types = {f'{pkg}/{name}': _parse_fields(blocks[0], pkg)}
    for block in blocks[1:]:
        block = block.lstrip('\n')
        first, _, body = block.partition('\n')
        if not first.startswith('MSG: '):
            raise ValueError(f'dependency block without "MSG: " line in {schema_name}')
        dpkg, dname = _split_type(first[5:].strip())
        types[f'{dpkg}/{dname}'] = _parse_fields(body, dpkg)
    return types


def has_header(definition: str) -> bool:
    """Whether a message's first field is a ``std_msgs/Header`` (its stamp is then readable)."""
    for raw in definition.split(_DELIMITER, 1)[0].splitlines():
        line = raw.split('#', 1)[0].strip()
        if line:
            t = line.split()[0]
            return t in ('std_msgs/Header', 'std_msgs/msg/Header', 'Header')
    return False


def header_stamp_ns(data: bytes) -> int | None:
    """Stamp (ns) of the leading ``std_msgs/Header`` of a CDR message, ``None`` if too short."""
    if len(data) < 12:
        return None
    endian = '<' if data[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nanosec


# --- QoS profiles ------------------------------------------------------------------------------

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


# --- metadata ----------------------------------------------------------------------------------

def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata (str -> str) from any JSON-able values: strings stay, others become JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def decode_metadata(values: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_metadata`: JSON texts are decoded, other strings stay."""
    out = {}
    for k, v in values.items():
        try:
            out[k] = json.loads(v)
        except (ValueError, TypeError):
            out[k] = v
    return out


def software_version() -> str:
    """bd_ros's version: the installed distribution's, else ``package.xml``'s, else unknown."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version('bd_ros')
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover
        pass
    xml = Path(__file__).resolve().parent.parent / 'package.xml'
    try:
        m = re.search(r'<version>([^<]+)</version>', xml.read_text(encoding='utf-8'))
        if m:
            return m.group(1).strip()
    except OSError:
        pass
    return 'unknown'


# --- writing -----------------------------------------------------------------------------------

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
    """

    def __init__(self, path: str | os.PathLike, *, bag: bool = True,
                 chunk_duration_s: float = 1.0, chunk_size_bytes: int = 4 << 20,
                 compression: str = 'zstd', overwrite: bool = False, _library: str = ''):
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
        library = _library or (f'bd_ros {software_version()}; '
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
        pkg, name = _split_type(type_name)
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
        if hasattr(self._mcap, 'flush'):
            self._mcap.flush()
        else:  # mcap < 1.2
            self._mcap._Writer__finalize_chunk()
            self._file.flush()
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

    def close(self) -> None:
        """Finish the file (summary, indexes, statistics) and write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        info = bag_metadata(self.path.name, self._topic_entries(), self._start_ns or 0,
                            (self._end_ns or 0) - (self._start_ns or 0))
        self._mcap.add_metadata(ROSBAG2_METADATA, {
            'serialized_metadata': yaml.safe_dump(info['rosbag2_bagfile_information'],
                                                  sort_keys=False)})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if self.bag_dir is not None:
            _write_bag_metadata(self.bag_dir, info)

    def _topic_entries(self) -> list[dict[str, Any]]:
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


def _write_bag_metadata(bag_dir: Path, info: Mapping[str, Any]) -> None:
    tmp = bag_dir / 'metadata.yaml.tmp'
    tmp.write_text(yaml.safe_dump(dict(info), sort_keys=False), encoding='utf-8')
    tmp.replace(bag_dir / 'metadata.yaml')


# --- reading -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One channel of a log."""

    channel_id: int
    name: str
    type_name: str            # schema name, pkg/msg/Type
    schema_encoding: str
    definition: str
    message_encoding: str
    qos_profiles: tuple       # of dicts (rosbag2 v9 form)
    type_hash: str
    count: int
    metadata: Mapping[str, str]


@dataclasses.dataclass(frozen=True)
class LogMessage:
    """One message: ``data`` is the serialized (CDR) payload."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    channel_id: int
    sequence: int


@dataclasses.dataclass
class _Chunk:
    start_ns: int
    end_ns: int
    offset: int           # of the compressed records within the file
    length: int
    uncompressed_size: int
    crc: int
    compression: str


class _Corrupt(Exception):
    """Internal: the bytes do not parse (``truncated`` when they end early)."""

    def __init__(self, message: str, offset: int, truncated: bool = False):
        super().__init__(message)
        self.offset = offset
        self.truncated = truncated


class _Buf:
    """Little-endian MCAP field reader over a bytes-like object with bound checks."""

    __slots__ = ('data', 'pos', 'end', 'base')

    def __init__(self, data, pos: int = 0, end: int | None = None, base: int = 0):
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end
        self.base = base

    def need(self, n: int) -> None:
        if n < 0 or self.pos + n > self.end:
            raise _Corrupt('field runs past its record', self.base + self.pos)

    def u8(self) -> int:
        self.need(1)
        self.pos += 1
        return self.data[self.pos - 1]

    def u16(self) -> int:
        self.need(2)
        v = struct.unpack_from('<H', self.data, self.pos)[0]
        self.pos += 2
        return v

    def u32(self) -> int:
        self.need(4)
        v = struct.unpack_from('<I', self.data, self.pos)[0]
        self.pos += 4
        return v

    def u64(self) -> int:
        self.need(8)
        v = struct.unpack_from('<Q', self.data, self.pos)[0]
        self.pos += 8
        return v

    def raw(self, n: int) -> bytes:
        self.need(n)
        self.pos += n
        return bytes(self.data[self.pos - n:self.pos])

    def string(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode('utf-8')
        except UnicodeDecodeError:
            raise _Corrupt('string is not UTF-8', self.base + self.pos) from None

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        self.need(n)
        stop = self.pos + n
        out = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        if self.pos != stop:
            raise _Corrupt('map runs past its length', self.base + self.pos)
        return out


def _records(data, start: int, end: int, base: int = 0) -> Iterator[tuple[int, int, int, int]]:
    """Yield ``(opcode, body_start, body_end, record_start)`` of the records in data[start:end]."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise _Corrupt('record header cut short', base + pos, truncated=True)
        op = data[pos]
        length = struct.unpack_from('<Q', data, pos + 1)[0]
        body = pos + 9
        if length > end - body:
            raise _Corrupt(f'record (opcode 0x{op:02x}) of {length} bytes runs past the end',
                           base + pos, truncated=True)
        yield op, body, body + length, pos
        pos = body + length


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > _MAX_CHUNK_BYTES:
        raise _Corrupt(f'implausible chunk size {size}', 0)
    if compression == '':
        out = data
    elif compression == 'zstd':
        import zstandard
        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
        parts, got = [], 0
        try:
            while got <= size:
                piece = reader.read(min(1 << 20, size + 1 - got))
                if not piece:
                    break
                parts.append(piece)
                got += len(piece)
        except zstandard.ZstdError:
            raise _Corrupt('chunk does not decompress', 0) from None
        out = b''.join(parts)
    elif compression == 'lz4':
        try:
            import lz4.frame
        except ImportError:
            raise _Corrupt('lz4 chunks need the lz4 package', 0) from None
        try:
            d = lz4.frame.LZ4FrameDecompressor()
            out = d.decompress(data, max_length=size + 1)
        except RuntimeError:
            raise _Corrupt('chunk does not decompress', 0) from None
    else:
        raise _Corrupt(f'unsupported chunk compression {compression!r}', 0)
    if len(out) != size:
        raise _Corrupt('chunk decompresses to the wrong size', 0)
    return out


@dataclasses.dataclass
class _Scan:
    """What a pass over a file found (strict or lenient)."""

    profile: str = ''
    library: str = ''
    schemas: dict = dataclasses.field(default_factory=dict)    # id -> (name, encoding, data)
    channels: dict = dataclasses.field(default_factory=dict)   # id -> (topic, sid, enc, meta)
    metadata: list = dataclasses.field(default_factory=list)   # (name, dict)
    chunks: list = dataclasses.field(default_factory=list)     # _Chunk
    loose: list = dataclasses.field(default_factory=list)      # LogMessage outside chunks
    counts: dict = dataclasses.field(default_factory=dict)     # channel id -> count
    data_end: bool = False
    footer: bool = False
    good_until: int = 8        # end offset of the last complete, valid record
    problem: str = ''


def _parse_message(b: _Buf, scan: _Scan, base: int) -> tuple[int, int, int, int, bytes]:
    cid = b.u16()
    seq = b.u32()
    log_time = b.u64()
    pub_time = b.u64()
    data = b.raw(b.end - b.pos)
    if cid not in scan.channels:
        raise _Corrupt(f'message on unknown channel {cid}', base)
    return cid, seq, log_time, pub_time, data


def _handle_record(op: int, b: _Buf, scan: _Scan, in_chunk: bool, messages: list | None,
                   base: int) -> None:
    if op == 0x03:  # Schema
        sid = b.u16()
        name, enc, data = b.string(), b.string(), b.raw(b.u32())
        if sid == 0:
            raise _Corrupt('schema id 0', base)
        scan.schemas[sid] = (name, enc, data)
    elif op == 0x04:  # Channel
        cid = b.u16()
        sid = b.u16()
        topic, enc, meta = b.string(), b.string(), b.str_map()
        if sid != 0 and sid not in scan.schemas:
            raise _Corrupt(f'channel {topic!r} refers to unknown schema {sid}', base)
        scan.channels[cid] = (topic, sid, enc, meta)
    elif op == 0x05:  # Message
        cid, seq, log_time, pub_time, data = _parse_message(b, scan, base)
        scan.counts[cid] = scan.counts.get(cid, 0) + 1
        if messages is not None:
            messages.append((log_time, len(messages), cid, seq, pub_time, data))
    elif op == 0x0C and not in_chunk:  # Metadata
        scan.metadata.append((b.string(), b.str_map()))
    elif op in (0x01, 0x02, 0x06, 0x0F) and in_chunk:
        raise _Corrupt(f'record 0x{op:02x} inside a chunk', base)


def _scan_chunk_records(raw: bytes, scan: _Scan, messages: list | None, base: int) -> None:
    for op, body, end, rec in _records(raw, 0, len(raw), base):
        _handle_record(op, _Buf(raw, body, end, base), scan, True, messages, base + rec)


def _read_chunk_header(b: _Buf) -> _Chunk:
    start_ns, end_ns, usize, crc = b.u64(), b.u64(), b.u64(), b.u32()
    compression = b.string()
    length = b.u64()
    b.need(length)
    return _Chunk(start_ns, end_ns, b.pos, length, usize, crc, compression)


def _scan_file(data, strict: bool) -> _Scan:
    """One pass over the data section. ``strict``: raise ``_Corrupt`` at the first problem.

    Lenient (for :func:`repair`): stop at the first record that does not parse and keep
    everything before it; a chunk whose CRC fails is skipped.
    """
    scan = _Scan()
    n = len(data)
    if n < 8 or bytes(data[:8]) != _MAGIC:
        raise _Corrupt('not an MCAP file (bad magic)', 0)
    data_crc = zlib.crc32(_MAGIC)
    try:
        for op, body, end, rec in _records(data, 8, n):
            b = _Buf(data, body, end)
            if op == 0x0F:  # DataEnd
                want = b.u32()
                if strict and want and want != data_crc:
                    raise _Corrupt('data section CRC mismatch', rec)
                scan.data_end = True
                scan.good_until = end
                break
            if rec == 8 and op != 0x01:
                raise _Corrupt('file does not start with a header record', rec)
            if op == 0x01:
                if rec != 8:
                    raise _Corrupt('second header record', rec)
                scan.profile, scan.library = b.string(), b.string()
            elif op == 0x06:
                chunk = _read_chunk_header(b)
                try:
                    raw = _decompress(chunk.compression,
                                      bytes(data[chunk.offset:chunk.offset + chunk.length]),
                                      chunk.uncompressed_size)
                    if chunk.crc and zlib.crc32(raw) != chunk.crc:
                        raise _Corrupt('chunk CRC mismatch', rec)
                    saved = (dict(scan.schemas), dict(scan.channels), dict(scan.counts))
                    try:
                        _scan_chunk_records(raw, scan, None, chunk.offset)
                    except _Corrupt:
                        scan.schemas, scan.channels, scan.counts = saved
                        raise
                except _Corrupt as exc:
                    if strict:
                        raise _Corrupt(f'{exc} (chunk at byte {rec})', rec) from None
                    scan.problem = scan.problem or f'skipped a damaged chunk at byte {rec}'
                else:
                    scan.chunks.append(chunk)
            else:
                msgs: list = []
                _handle_record(op, b, scan, False, msgs, rec)
                for log_time, _, cid, seq, pub, payload in msgs:
                    scan.loose.append(LogMessage(scan.channels[cid][0], log_time, pub, payload,
                                                 cid, seq))
            data_crc = zlib.crc32(data[rec:end], data_crc)
            scan.good_until = end
    except _Corrupt as exc:
        if strict:
            raise
        scan.problem = f'{exc} at byte {exc.offset}'
    if strict:
        if not scan.data_end:
            raise _Corrupt('no data end record', scan.good_until, truncated=True)
        _check_summary(data, scan.good_until)
        scan.footer = True
    return scan


def _check_summary(data, data_end: int) -> None:
    """Check the summary section, footer and closing magic after the data section."""
    n = len(data)
    if n < data_end + 8 + 29 or bytes(data[n - 8:]) != _MAGIC:
        raise _Corrupt('no footer (file ends early)', data_end, truncated=True)
    foot = n - 8 - 29
    if data[foot] != 0x02 or struct.unpack_from('<Q', data, foot + 1)[0] != 20:
        raise _Corrupt('no footer record', foot, truncated=True)
    summary_start, offset_start, crc = struct.unpack_from('<QQI', data, foot + 9)
    if summary_start:
        if not data_end <= summary_start <= foot or (offset_start and not
                                                     summary_start <= offset_start <= foot):
            raise _Corrupt('footer points outside the summary', foot)
        if crc and zlib.crc32(data[summary_start:foot + 9 + 16]) != crc:
            raise _Corrupt('summary CRC mismatch', summary_start)
        for _ in _records(data, summary_start, foot):
            pass


def resolve_log_path(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(mcap_file, bag_dir or None)`` of a log given as a bag directory or an ``.mcap``.

    Raises :class:`LogError` for a missing path or a directory without exactly one ``.mcap``.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise LogError(f'{p}: no such file or directory')
    if p.is_dir():
        meta = p / 'metadata.yaml'
        names: list[str] = []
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
    return p, None


class LogReader:
    """A validated, complete MCAP log (strict: see the module docstring).

    Parameters
    ----------
    path : str or Path
        A bag directory or an ``.mcap`` file.

    Attributes
    ----------
    path : Path
        The ``.mcap`` file. ``bag_dir`` is its bag directory, or ``None``.
    topics : dict of str to TopicInfo
        By topic name (the first channel of a name when several share it).
    metadata : dict of str to dict
        Metadata records by name, values decoded by :func:`decode_metadata`.
    start_ns, end_ns : int
        Log time of the first and last message (0 when empty).
    """

    def __init__(self, path: str | os.PathLike):
        self.path, self.bag_dir = resolve_log_path(path)
        try:
            with open(self.path, 'rb') as f:
                self._data = f.read()
        except IsADirectoryError:
            raise LogError(f'{self.path}: is a directory') from None
        except OSError as exc:
            raise LogError(f'{self.path}: cannot read: {exc.strerror}') from None
        if not self._data:
            raise LogError(f'{self.path}: empty file')
        try:
            scan = _scan_file(self._data, strict=True)
        except _Corrupt as exc:
            hint = f" (try 'bd-log repair {path}')" if exc.truncated else ''
            kind = 'truncated' if exc.truncated else 'corrupted'
            raise LogError(f'{self.path}: {kind} log: {exc} at byte {exc.offset}{hint}') from None
        self.profile, self.library = scan.profile, scan.library
        self._scan = scan
        self.channels: dict[int, TopicInfo] = {}
        for cid, (topic, sid, enc, meta) in scan.channels.items():
            name, senc, sdata = scan.schemas.get(sid, ('', '', b''))
            try:
                definition = sdata.decode('utf-8')
            except UnicodeDecodeError:
                raise LogError(f'{self.path}: corrupted log: schema {name!r} is not text') \
                    from None
            try:
                qos = tuple(parse_qos_profiles(meta.get('offered_qos_profiles', '')))
            except LogError as exc:
                raise LogError(f'{self.path}: topic {topic}: {exc}') from None
            self.channels[cid] = TopicInfo(cid, topic, name, senc, definition, enc, qos,
                                           meta.get('topic_type_hash', ''),
                                           scan.counts.get(cid, 0), meta)
        self.topics: dict[str, TopicInfo] = {}
        for info in self.channels.values():
            self.topics.setdefault(info.name, info)
        self.metadata: dict[str, dict[str, Any]] = {}
        for name, values in scan.metadata:
            self.metadata.setdefault(name, {}).update(decode_metadata(values))
        times = [(c.start_ns, c.end_ns) for c in scan.chunks]
        times += [(m.log_time_ns, m.log_time_ns) for m in scan.loose]
        self.message_count = sum(scan.counts.values())
        if self.message_count:
            self.start_ns = min(t[0] for t in times)
            self.end_ns = max(t[1] for t in times)
        else:
            self.start_ns = self.end_ns = 0
        self._decoders: dict[int, CdrDecoder] = {}

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    @property
    def chunks(self) -> list:
        """The chunks in file order (``start_ns``, ``end_ns``, ``compression``, sizes)."""
        return list(self._scan.chunks)

    def counts(self) -> dict[str, int]:
        """Messages per topic name."""
        out: dict[str, int] = {}
        for info in self.channels.values():
            out[info.name] = out.get(info.name, 0) + info.count
        return out

    def _chunk_messages(self, chunk: _Chunk, wanted: set[int] | None) -> list:
        raw = _decompress(chunk.compression,
                          self._data[chunk.offset:chunk.offset + chunk.length],
                          chunk.uncompressed_size)
        found: list = []
        scan = _Scan(channels=self._scan.channels, schemas=dict(self._scan.schemas))
        _scan_chunk_records(raw, scan, found, chunk.offset)
        out = []
        for log_time, order, cid, seq, pub, data in found:
            if wanted is None or cid in wanted:
                out.append((log_time, order, LogMessage(self.channels[cid].name, log_time, pub,
                                                        data, cid, seq)))
        out.sort(key=lambda x: (x[0], x[1]))
        return out

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        """Messages in log-time order (file order among equal times).

        Chunks are decompressed as the iteration reaches them, so memory stays bounded by the
        overlap of chunks in time.
        """
        wanted = None
        if topics is not None:
            names = set(topics)
            wanted = {cid for cid, t in self.channels.items() if t.name in names}
        chunks = sorted(self._scan.chunks, key=lambda c: c.start_ns)
        heap: list = []
        serial = 0
        for m in self._scan.loose:
            if wanted is None or m.channel_id in wanted:
                heap.append((m.log_time_ns, serial, m))
                serial += 1
        heapq.heapify(heap)
        i = 0
        while True:
            while i < len(chunks) and (not heap or chunks[i].start_ns <= heap[0][0]):
                if end_ns is None or chunks[i].start_ns <= end_ns:
                    if start_ns is None or chunks[i].end_ns >= start_ns:
                        try:
                            found = self._chunk_messages(chunks[i], wanted)
                        except _Corrupt as exc:
                            raise LogError(f'{self.path}: corrupted log: {exc}') from None
                        for t, _, m in found:
                            heapq.heappush(heap, (t, serial, m))
                            serial += 1
                i += 1
            if not heap:
                return
            t, _, m = heapq.heappop(heap)
            if start_ns is not None and t < start_ns:
                continue
            if end_ns is not None and t > end_ns:
                continue
            yield m

    def decoder(self, topic: str) -> 'CdrDecoder':
        """A decoder for the messages of ``topic`` (from the schema stored in the log)."""
        info = self.topics.get(topic)
        if info is None:
            raise LogError(f'{self.path}: no topic {topic}')
        if info.channel_id not in self._decoders:
            if info.message_encoding != 'cdr' or info.schema_encoding != 'ros2msg':
                raise LogError(f'{self.path}: topic {topic}: cannot decode '
                               f'{info.message_encoding}/{info.schema_encoding} messages')
            try:
                self._decoders[info.channel_id] = CdrDecoder(info.type_name, info.definition)
            except (ValueError, LookupError) as exc:
                raise LogError(f'{self.path}: topic {topic}: bad schema: {exc}') from None
        return self._decoders[info.channel_id]

    def decoded(self, topic: str) -> Iterator[tuple[LogMessage, dict]]:
        """``(message, decoded dict)`` of every message of ``topic`` in log-time order."""
        dec = self.decoder(topic)
        for m in self.messages([topic]):
            try:
                yield m, dec.decode(m.data)
            except LogError as exc:
                raise LogError(f'{self.path}: {topic} at log time {m.log_time_ns}: {exc}') \
                    from None


# --- CDR decoding ------------------------------------------------------------------------------

class CdrDecoder:
    """Decode CDR (XCDR1) bytes of a ROS 2 message into nested dicts, from ``ros2msg`` text.

    Parameters
    ----------
    type_name : str
        The root type, ``pkg/msg/Type``.
    definition : str
        Its full schema text (root and dependencies, as :func:`message_definition` builds).

    Raises
    ------
    ValueError
        When the definition is malformed or lacks a dependency.
    """

    def __init__(self, type_name: str, definition: str):
        self.types = _split_definition(type_name, definition)
        pkg, name = _split_type(type_name)
        self.root = f'{pkg}/{name}'
        for fields in self.types.values():
            for f in fields:
                if '/' in f.base and f.base not in self.types:
                    raise ValueError(f'definition of {type_name} lacks {f.base}')

    def decode(self, data: bytes) -> dict:
        """Decode one message; :class:`LogError` when the bytes do not fit the definition."""
        if len(data) < 4:
            raise LogError('message shorter than its CDR header')
        if data[0] != 0 or data[1] > 3:
            raise LogError(f'unsupported CDR encapsulation {bytes(data[:2]).hex()}')
        self._e = '<' if data[1] & 1 else '>'
        self._d = data
        self._p = 4
        try:
            return self._struct(self.root, 0)
        except (struct.error, IndexError, UnicodeDecodeError, OverflowError, MemoryError):
            raise LogError('message does not match its schema') from None

    def _align(self, n: int) -> None:
        r = (self._p - 4) % n
        if r:
            self._p += n - r

    def _prim(self, base: str, count: int | None):
        code, size = _PRIMITIVES[base]
        self._align(size)
        if count is None:
            v = struct.unpack_from(self._e + code, self._d, self._p)[0]
            self._p += size
            return v
        if count * size > len(self._d) - self._p:
            raise LogError('array runs past the message')
        v = struct.unpack_from(f'{self._e}{count}{code}', self._d, self._p)
        self._p += size * count
        return bytes(v) if base in ('uint8', 'byte', 'char', 'octet') else list(v)

    def _string(self, base: str) -> str:
        self._align(4)
        n = struct.unpack_from(self._e + 'I', self._d, self._p)[0]
        self._p += 4
        if base == 'wstring':
            if 2 * n > len(self._d) - self._p:
                raise LogError('wstring runs past the message')
            raw = self._d[self._p:self._p + 2 * n]
            self._p += 2 * n
            return raw.decode('utf-16-le' if self._e == '<' else 'utf-16-be')
        if n > len(self._d) - self._p:
            raise LogError('string runs past the message')
        raw = self._d[self._p:self._p + n]
        self._p += n
        return raw[:-1].decode('utf-8') if n and raw[-1] == 0 else raw.decode('utf-8')

    def _value(self, base: str, depth: int):
        if base in _STRINGS:
            return self._string(base)
        if base in _PRIMITIVES:
            return self._prim(base, None)
        return self._struct(base, depth + 1)

    def _struct(self, type_key: str, depth: int) -> dict:
        if depth > 64:
            raise LogError('message nests too deep')
        fields = self.types[type_key]
        if not fields:  # an empty message is serialised as one uint8
            self._prim('uint8', None)
            return {}
        out = {}
        for f in fields:
            if f.array is None:
                out[f.name] = self._value(f.base, depth)
                continue
            if f.array < 0:
                self._align(4)
                n = struct.unpack_from(self._e + 'I', self._d, self._p)[0]
                self._p += 4
                if n > len(self._d) - self._p:
                    raise LogError('sequence runs past the message')
            else:
                n = f.array
            if f.base in _PRIMITIVES:
                out[f.name] = self._prim(f.base, n)
            else:
                out[f.name] = [self._value(f.base, depth) for _ in range(n)]
        return out


# --- repair ------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RepairResult:
    """What :func:`repair` did."""

    path: Path
    was_complete: bool
    messages: int
    chunks_kept: int
    bytes_dropped: int
    problem: str
    backup: Path | None

    def summary(self) -> str:
        if self.was_complete:
            return f'{self.path}: complete, {self.messages} messages; rebuilt metadata'
        kept = f'{self.messages} messages in {self.chunks_kept} chunks kept'
        return (f'{self.path}: repaired, {kept}, {self.bytes_dropped} trailing bytes dropped'
                + (f' ({self.problem})' if self.problem else '')
                + (f'; original kept as {self.backup}' if self.backup else ''))


def repair(path: str | os.PathLike, backup: bool = True) -> RepairResult:
    """Rebuild a truncated log into a complete one, in place.

    Everything up to the first damaged record is kept (a recorder killed mid-run loses at most
    the chunk it had open); the summary, statistics, chunk and message indexes and, for a bag,
    ``metadata.yaml`` are rebuilt. A complete log is left as it is, only its ``metadata.yaml``
    rewritten.

    Parameters
    ----------
    path : str or Path
        Bag directory or ``.mcap`` file.
    backup : bool
        Keep the damaged original as ``<file>.broken``.

    Raises
    ------
    LogError
        When nothing can be salvaged (not an MCAP file, empty, no header).
    """
    mcap_path, bag_dir = resolve_log_path(path)
    if bag_dir is None and (mcap_path.parent / 'metadata.yaml').is_file():
        bag_dir = mcap_path.parent
    try:
        data = mcap_path.read_bytes()
    except OSError as exc:
        raise LogError(f'{mcap_path}: cannot read: {exc.strerror}') from None
    if not data:
        raise LogError(f'{mcap_path}: empty file, nothing to repair')
    try:
        strict = LogReader(mcap_path)
    except LogError:
        strict = None
    if strict is not None:
        if bag_dir is not None:
            topics = [{'name': t.name, 'type': t.type_name,
                       'offered_qos_profiles': list(t.qos_profiles),
                       'type_description_hash': t.type_hash, 'message_count': t.count}
                      for t in strict.channels.values()]
            _write_bag_metadata(bag_dir, bag_metadata(mcap_path.name, topics, strict.start_ns,
                                                      strict.duration_ns))
        return RepairResult(mcap_path, True, strict.message_count, len(strict._scan.chunks), 0,
                            '', None)
    try:
        scan = _scan_file(data, strict=False)
    except _Corrupt as exc:
        raise LogError(f'{mcap_path}: cannot repair: {exc}') from None
    if not scan.profile and not scan.channels:
        raise LogError(f'{mcap_path}: cannot repair: no usable records')
    tmp = mcap_path.with_name(mcap_path.stem + '.repair-tmp.mcap')
    writer = LogWriter(tmp, bag=False, overwrite=True, _library=scan.library)
    sid_map: dict[int, int] = {}
    cid_map: dict[int, int] = {}
    for sid, (name, enc, sdata) in scan.schemas.items():
        sid_map[sid] = writer._mcap.register_schema(name, enc, sdata)
    for cid, (topic, sid, enc, meta) in scan.channels.items():
        name = scan.schemas.get(sid, ('',))[0]
        new = writer._mcap.register_channel(topic, enc, sid_map.get(sid, 0), meta)
        writer._channels[new] = _ChannelInfo(topic, name, dict(meta))
        cid_map[cid] = new
    for name, values in scan.metadata:
        if name != ROSBAG2_METADATA:
            writer._mcap.add_metadata(name, values)
    count = 0
    for m in _salvaged_messages(data, scan):
        writer.write(cid_map[m.channel_id], m.data, m.log_time_ns, m.publish_time_ns,
                     m.sequence)
        count += 1
    writer.close()
    kept_backup = None
    if backup:
        kept_backup = mcap_path.with_name(mcap_path.name + '.broken')
        os.replace(mcap_path, kept_backup)
    os.replace(tmp, mcap_path)
    if bag_dir is not None:
        entries = writer._topic_entries()
        _write_bag_metadata(bag_dir, bag_metadata(mcap_path.name, entries,
                                                  writer._start_ns or 0,
                                                  (writer._end_ns or 0) - (writer._start_ns or 0)))
    return RepairResult(mcap_path, False, count, len(scan.chunks),
                        len(data) - scan.good_until, scan.problem, kept_backup)


def _salvaged_messages(data: bytes, scan: _Scan) -> Iterator[LogMessage]:
    """Messages of a lenient scan in log-time order."""
    reader = LogReader.__new__(LogReader)
    reader._data = data
    reader._scan = scan
    reader.path = Path('<salvage>')
    reader.channels = {cid: TopicInfo(cid, t, '', '', '', enc, (), '', 0, meta)
                       for cid, (t, sid, enc, meta) in scan.channels.items()}
    return reader.messages()
