"""Reading a log: the ``mcap`` library's readers behind a strict layer of one-line errors.

Opening a log checks it before anything is used, so that a missing, empty, truncated,
corrupted or foreign file raises :class:`LogError` (one line, never a traceback):

1. a file whose summary indexes every message (what rosbag2, this package and the ``mcap``
   writers write): the footer, the summary and its CRC, the data section's CRC (over the raw
   bytes, when the writer stored it) and the indexed metadata records; the records of the
   data section are not parsed;
2. any other file: one pass over every record with the library's
   :class:`~mcap.stream_reader.StreamReader`, chunks decompressed and their CRCs checked.

Messages are then read as the iteration goes, through the chunk indexes with the library's
:class:`~mcap.reader.SeekingReader` (one chunk at a time: memory bounded by the chunks that
overlap in time), or for a file of the second kind in one streaming pass. Damage found only
while reading messages (where a writer stored no CRCs) is a :class:`LogError` too.
"""
from __future__ import annotations

import dataclasses
import io
import operator
import os
import zlib
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

from bd_ros.logio.bag import resolve_log_path
from bd_ros.logio.decoding import message_decoder
from bd_ros.logio.errors import LogError
from bd_ros.logio.metadata import decode_metadata
from bd_ros.logio.qos import parse_qos_profiles

__all__ = ['LogReader', 'LogMessage', 'TopicInfo', 'ChunkInfo']

_MAGIC = b'\x89MCAP0\r\n'
_log_time = operator.attrgetter('log_time')
# Chunks claiming more than this are refused as corrupt: bounds memory whatever a damaged
# length says.
_MAX_CHUNK_BYTES = 1 << 30
# Opcode and length before every record's body.
_RECORD_FRAMING = 1 + 8
# Sizes of the footer and data end records with their framing (opcode, length), MCAP v0.
_FOOTER_OPCODE, _FOOTER_LENGTH = 0x02, 1 + 8 + 20
_DATA_END_OPCODE, _DATA_END_LENGTH = 0x0F, 1 + 8 + 4
# opcode, record length, summary start, summary offset start: the footer bytes its CRC covers.
_FOOTER_CRC_PREFIX = 1 + 8 + 8 + 8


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


@dataclasses.dataclass(frozen=True)
class ChunkInfo:
    """One chunk: message log times, where its record lies in the file, its compression."""

    start_ns: int
    end_ns: int
    offset: int               # of the chunk record in the file
    length: int               # of the chunk record, bytes
    compression: str


class _Corrupt(Exception):
    """Internal: the file does not parse (``truncated`` when it ends early)."""

    def __init__(self, message: str, truncated: bool = False):
        super().__init__(message)
        self.truncated = truncated


@dataclasses.dataclass
class _Scan:
    """What one pass over a file found."""

    profile: str = ''
    library: str = ''
    schemas: dict = dataclasses.field(default_factory=dict)        # data section, by id
    channels: dict = dataclasses.field(default_factory=dict)
    summary_schemas: dict = dataclasses.field(default_factory=dict)  # summary section, by id
    summary_channels: dict = dataclasses.field(default_factory=dict)
    statistics: Any = None
    chunk_indexes: list = dataclasses.field(default_factory=list)
    chunks: list = dataclasses.field(default_factory=list)         # ChunkInfo
    metadata: list = dataclasses.field(default_factory=list)       # (name, dict)
    counts: dict = dataclasses.field(default_factory=dict)         # counted messages by channel
    start_ns: int | None = None
    end_ns: int | None = None
    in_order: bool = True      # messages in file order are in log-time order
    last_ns: int = -1

    def record(self, r) -> None:
        """Take a schema, channel or message record of the data section into account."""
        from mcap import records as rec
        if isinstance(r, rec.Schema):
            self.schemas[r.id] = r
        elif isinstance(r, rec.Channel):
            if r.schema_id and r.schema_id not in self.schemas:
                raise _Corrupt(f'channel {r.topic!r} refers to unknown schema {r.schema_id}')
            self.channels[r.id] = r
        elif isinstance(r, rec.Message):
            if r.channel_id not in self.channels:
                raise _Corrupt(f'message on unknown channel {r.channel_id}')
            t = r.log_time
            self.counts[r.channel_id] = self.counts.get(r.channel_id, 0) + 1
            self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
            self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
            self.in_order = self.in_order and t >= self.last_ns
            self.last_ns = t


def _scan(f, size: int) -> _Scan:
    """One pass over every record of an open file (chunks decompressed) with the library's
    stream reader, for a file without a summary that indexes it; ``_Corrupt`` if damaged.

    Only the data section is used (a summary, if any, was checked by :func:`_summary_scan`).
    """
    from mcap import records as rec
    from mcap.stream_reader import StreamReader, breakup_chunk

    scan = _Scan()
    reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)
    pos, data_end, first = 8, False, True
    for r in reader.records:
        if first and not isinstance(r, rec.Header):
            raise _Corrupt('file does not start with a header record')
        first = False
        if isinstance(r, rec.DataEnd):
            data_end = True
        elif data_end:
            pass
        elif isinstance(r, rec.Header):
            scan.profile, scan.library = r.profile, r.library
        elif isinstance(r, rec.Chunk):
            if r.uncompressed_size > _MAX_CHUNK_BYTES:
                raise _Corrupt(f'implausible chunk size {r.uncompressed_size}')
            if r.compression not in ('', 'zstd', 'lz4'):
                raise _Corrupt(f'unsupported chunk compression {r.compression!r}')
            scan.chunks.append(ChunkInfo(r.message_start_time, r.message_end_time, pos,
                                         f.tell() - pos, r.compression))
            for inner in breakup_chunk(r, validate_crc=True):
                scan.record(inner)
        elif isinstance(r, rec.Metadata):
            scan.metadata.append((r.name, dict(r.metadata)))
        else:
            scan.record(r)
        pos = f.tell()
    if not data_end:
        raise _Corrupt('no data end record')
    return scan


def _summary_scan(f, size: int) -> _Scan | None:
    """What the summary says of a file, checked against its CRCs; ``None`` without a summary
    that indexes every message (the file is then read with :func:`_scan`).

    Reads only the footer, the summary, the metadata records and, when the writer stored its
    CRC, the data section as raw bytes (for the CRC): no record of the data section is parsed.
    """
    from mcap import records as rec
    from mcap.stream_reader import StreamReader

    def record_at(offset: int, stream=None):
        stream = stream or f
        stream.seek(offset)
        return next(iter(StreamReader(stream, skip_magic=True, record_size_limit=size).records))

    footer_pos = size - len(_MAGIC) - _FOOTER_LENGTH
    if footer_pos < 8:
        raise _Corrupt('no footer (file ends early)', truncated=True)
    f.seek(footer_pos)
    tail = f.read(_FOOTER_LENGTH + len(_MAGIC))
    if tail[-len(_MAGIC):] != _MAGIC or tail[0] != _FOOTER_OPCODE:
        raise _Corrupt('no footer (file ends early)', truncated=True)
    footer = record_at(0, io.BytesIO(tail))
    if not footer.summary_start:
        return None
    data_end_pos = footer.summary_start - _DATA_END_LENGTH
    if not 8 < data_end_pos < footer_pos:
        raise _Corrupt('footer points outside the file')
    if footer.summary_crc:
        f.seek(footer.summary_start)
        covered = f.read(footer_pos + _FOOTER_CRC_PREFIX - footer.summary_start)
        if zlib.crc32(covered) != footer.summary_crc:
            raise _Corrupt('summary CRC mismatch')
    f.seek(data_end_pos)
    data_end = f.read(_DATA_END_LENGTH)
    if data_end[0] != _DATA_END_OPCODE:
        return None     # a data end record of another length: read the whole file
    data_crc = record_at(0, io.BytesIO(data_end)).data_section_crc
    if data_crc:
        f.seek(0)
        crc, left = 0, data_end_pos
        while left:
            block = f.read(min(left, 1 << 22))
            crc, left = zlib.crc32(block, crc), left - len(block)
        if crc != data_crc:
            raise _Corrupt('data section CRC mismatch')
    scan = _Scan()
    metadata_offsets = []
    f.seek(footer.summary_start)
    for r in StreamReader(f, skip_magic=True, record_size_limit=size).records:
        if isinstance(r, rec.Schema):
            scan.summary_schemas[r.id] = r
        elif isinstance(r, rec.Channel):
            scan.summary_channels[r.id] = r
        elif isinstance(r, rec.Statistics):
            scan.statistics = r
        elif isinstance(r, rec.ChunkIndex):
            scan.chunk_indexes.append(r)
        elif isinstance(r, rec.MetadataIndex):
            metadata_offsets.append(r.offset)
    stats = scan.statistics
    if stats is None or stats.chunk_count != len(scan.chunk_indexes) or (
            stats.message_count and not (scan.chunk_indexes and scan.summary_channels)):
        return None
    for index in scan.chunk_indexes:
        end = index.chunk_start_offset + index.chunk_length
        if not 8 < index.chunk_start_offset < end <= data_end_pos \
                or index.uncompressed_size > _MAX_CHUNK_BYTES:
            raise _Corrupt('the summary indexes a chunk outside the data section')
        if index.compression not in ('', 'zstd', 'lz4'):
            raise _Corrupt(f'unsupported chunk compression {index.compression!r}')
        scan.chunks.append(ChunkInfo(index.message_start_time, index.message_end_time,
                                     index.chunk_start_offset, index.chunk_length,
                                     index.compression))
    scan.chunks.sort(key=lambda c: c.offset)
    for offset in metadata_offsets:
        r = record_at(offset) if 8 < offset < data_end_pos else None
        if not isinstance(r, rec.Metadata):
            raise _Corrupt('the summary indexes metadata that is not there')
        scan.metadata.append((r.name, dict(r.metadata)))
    f.seek(0)
    header = next(iter(StreamReader(f, record_size_limit=size).records))
    if not isinstance(header, rec.Header):
        raise _Corrupt('file does not start with a header record')
    scan.profile, scan.library = header.profile, header.library
    return scan


def _open_scan(path: Path) -> tuple[_Scan, bool]:
    """The scan of a file and whether its summary indexes every message; ``LogError``."""
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            if size == 0:
                raise LogError(f'{path}: empty file')
            if f.read(8) != _MAGIC:
                raise LogError(f'{path}: not an MCAP file (bad magic)')
            try:
                scan = _summary_scan(f, size)
                indexed = scan is not None
                if scan is None:
                    f.seek(0)
                    scan = _scan(f, size)
            except _Corrupt as exc:
                raise _classified(path, exc, False) from None
            except Exception as exc:  # the library's errors: McapError, struct, EOF, zstd, ...
                raise _classified(path, _Corrupt(_describe(exc)), f.tell() >= size) from None
    except IsADirectoryError:
        raise LogError(f'{path}: is a directory') from None
    except OSError as exc:
        raise LogError(f'{path}: cannot read: {exc.strerror}') from None
    return scan, indexed


def _describe(exc: Exception) -> str:
    text = ' '.join(str(exc).split())
    if type(exc).__name__ == 'EndOfFile' or not text:
        return 'file ends early' if type(exc).__name__ == 'EndOfFile' else type(exc).__name__
    return text


def _classified(path: Path, exc: _Corrupt, at_end: bool) -> LogError:
    if exc.truncated or at_end:
        return LogError(f'{path}: truncated log: {exc} (try \'bd-log repair {path}\')')
    return LogError(f'{path}: corrupted log: {exc}')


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
    profile, library : str
        The header's profile (``ros2`` for rosbag2 logs) and writing library.
    channels : dict of int to TopicInfo
        By channel id.
    topics : dict of str to TopicInfo
        By topic name (the first channel of a name when several share it).
    metadata : dict of str to dict
        Metadata records by name, values decoded by :func:`decode_metadata`.
    message_count : int
        Messages in the log.
    start_ns, end_ns, duration_ns : int
        Log time of the first and last message and their difference (0 when empty).
    chunks : list of ChunkInfo
        The chunks in file order.

    Raises
    ------
    LogError
        For a missing, empty, truncated, corrupted or foreign file (one line; a truncated log
        names ``bd-log repair``).
    """

    def __init__(self, path: str | os.PathLike):
        self.path, self.bag_dir = resolve_log_path(path)
        scan, self._indexed = _open_scan(self.path)
        self.profile, self.library = scan.profile, scan.library
        self._size = self.path.stat().st_size
        self._in_order = scan.in_order
        if self._indexed:
            schemas, channels = scan.summary_schemas, scan.summary_channels
            counts = dict(scan.statistics.channel_message_counts)
            self.message_count = scan.statistics.message_count
            times = (scan.statistics.message_start_time, scan.statistics.message_end_time)
        else:
            schemas, channels, counts = scan.schemas, scan.channels, scan.counts
            self.message_count = sum(counts.values())
            times = (scan.start_ns or 0, scan.end_ns or 0)
        self.start_ns, self.end_ns = times if self.message_count else (0, 0)
        self.chunks: list[ChunkInfo] = list(scan.chunks)
        # Chunks in file order whose log times do not overlap can be read one after the other.
        self._chunks_in_order = all(a.end_ns <= b.start_ns
                                    for a, b in zip(self.chunks, self.chunks[1:]))
        self.channels: dict[int, TopicInfo] = {
            cid: self._topic_info(c, schemas, counts.get(cid, 0)) for cid, c in channels.items()}
        self.topics: dict[str, TopicInfo] = {}
        for info in self.channels.values():
            self.topics.setdefault(info.name, info)
        self.metadata: dict[str, dict[str, Any]] = {}
        for name, values in scan.metadata:
            self.metadata.setdefault(name, {}).update(decode_metadata(values))
        self._decoders: dict[int, Callable[[bytes], dict]] = {}

    def _topic_info(self, channel, schemas: dict, count: int) -> TopicInfo:
        schema = schemas.get(channel.schema_id)
        if channel.schema_id and schema is None:
            raise LogError(f'{self.path}: corrupted log: channel {channel.topic!r} refers to '
                           f'unknown schema {channel.schema_id}')
        try:
            definition = schema.data.decode('utf-8') if schema else ''
        except UnicodeDecodeError:
            raise LogError(f'{self.path}: corrupted log: schema {schema.name!r} is not text') \
                from None
        meta = dict(channel.metadata)
        try:
            qos = tuple(parse_qos_profiles(meta.get('offered_qos_profiles', '')))
        except LogError as exc:
            raise LogError(f'{self.path}: topic {channel.topic}: {exc}') from None
        return TopicInfo(channel.id, channel.topic, schema.name if schema else '',
                         schema.encoding if schema else '', definition,
                         channel.message_encoding, qos, meta.get('topic_type_hash', ''), count,
                         meta)

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    def counts(self) -> dict[str, int]:
        """Messages per topic name."""
        out: dict[str, int] = {}
        for info in self.channels.values():
            out[info.name] = out.get(info.name, 0) + info.count
        return out

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        """Messages in log-time order (file order among equal times), ``start_ns`` to
        ``end_ns`` inclusive.

        Read as the iteration goes: through the chunk indexes, one chunk at a time, or in one
        streaming pass for a file without indexes (messages out of log-time order in such a file
        are sorted in memory). Raises :class:`LogError` when the file turns out damaged.
        """
        from mcap.reader import NonSeekingReader, SeekingReader

        names = None if topics is None else set(topics)
        if start_ns is not None and end_ns is not None and start_ns > end_ns:
            return
        try:
            with open(self.path, 'rb') as f:
                if self._indexed and self._chunks_in_order:
                    yield from self._chunk_by_chunk(f, names, start_ns, end_ns)
                    return
                if self._indexed:
                    reader = SeekingReader(f, validate_crcs=True, record_size_limit=self._size)
                    ordered = True
                else:
                    reader = NonSeekingReader(f, validate_crcs=True,
                                              record_size_limit=self._size)
                    ordered = not self._in_order
                for _, channel, m in reader.iter_messages(names, log_time_order=ordered,
                                                          starting_at=start_ns,
                                                          ending_at=end_ns):
                    yield LogMessage(channel.topic, m.log_time, m.publish_time, m.data,
                                     m.channel_id, m.sequence)
        except OSError as exc:
            raise LogError(f'{self.path}: cannot read: {exc.strerror}') from None
        except Exception as exc:  # the library's errors on a damaged chunk
            raise LogError(f'{self.path}: corrupted log: {_describe(exc)}') from None

    def _chunk_by_chunk(self, f, names, start_ns, end_ns) -> Iterator[LogMessage]:
        """The messages of chunks that follow each other in time, one chunk at a time, each
        sorted by log time (stable: file order among equal times).

        The same order as the library's :class:`~mcap.reader.SeekingReader` gives, without its
        queue of every message ordered by Python comparisons.
        """
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk, Message
        from mcap.stream_reader import breakup_chunk

        lo = -1 if start_ns is None else start_ns
        hi = 1 << 64 if end_ns is None else end_ns
        wanted = {cid for cid, t in self.channels.items() if names is None or t.name in names}
        for c in self.chunks:
            if c.end_ns < lo or c.start_ns > hi:
                continue
            f.seek(c.offset + _RECORD_FRAMING)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            found = [r for r in records if isinstance(r, Message) and r.channel_id in wanted
                     and lo <= r.log_time <= hi]
            found.sort(key=_log_time)
            for m in found:
                yield LogMessage(self.channels[m.channel_id].name, m.log_time, m.publish_time,
                                 m.data, m.channel_id, m.sequence)

    def decoded(self, topic: str) -> Iterator[tuple[LogMessage, dict]]:
        """``(message, decoded dict)`` of every message of ``topic`` in log-time order.

        The dict holds the message's fields by their ``.msg`` names: nested dicts, lists,
        numbers, ``str`` and ``bytes`` (``uint8``/``byte`` arrays).
        """
        info = self.topics.get(topic)
        if info is None:
            raise LogError(f'{self.path}: no topic {topic}')
        decode = self._decoders.get(info.channel_id)
        if decode is None:
            try:
                decode = message_decoder(info.type_name, info.schema_encoding,
                                         info.definition.encode('utf-8'), info.message_encoding)
            except LogError as exc:
                raise LogError(f'{self.path}: topic {topic}: {exc}') from None
            self._decoders[info.channel_id] = decode
        for m in self.messages([topic]):
            try:
                yield m, decode(m.data)
            except LogError as exc:
                raise LogError(f'{self.path}: {topic} at log time {m.log_time_ns}: {exc}') \
                    from None
