"""Repair: a truncated log (a recorder killed by SIGKILL or a power loss) made complete again.

The damaged file is streamed with the ``mcap`` library's stream reader, leniently: every record
up to the first one that does not parse is kept, a chunk whose CRC fails or that does not
decompress is skipped, and what was kept is written anew with :class:`~bd_ros.logio.writer.
LogWriter` (summary, statistics, chunk and message indexes, and for a bag ``metadata.yaml``).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from bd_ros.logio.bag import bag_metadata, resolve_log_path, write_bag_metadata
from bd_ros.logio.errors import LogError
from bd_ros.logio.metadata import ROSBAG2_METADATA
from bd_ros.logio.reader import LogReader
from bd_ros.logio.writer import LogWriter

__all__ = ['RepairResult', 'repair']

_MAGIC = b'\x89MCAP0\r\n'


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
        """One line for the user."""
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
        size = mcap_path.stat().st_size
    except OSError as exc:
        raise LogError(f'{mcap_path}: cannot read: {exc.strerror}') from None
    if size == 0:
        raise LogError(f'{mcap_path}: empty file, nothing to repair')
    try:
        complete = LogReader(mcap_path)
    except LogError:
        complete = None
    if complete is not None:
        if bag_dir is not None:
            topics = [{'name': t.name, 'type': t.type_name,
                       'offered_qos_profiles': list(t.qos_profiles),
                       'type_description_hash': t.type_hash, 'message_count': t.count}
                      for t in complete.channels.values()]
            write_bag_metadata(bag_dir, bag_metadata(mcap_path.name, topics, complete.start_ns,
                                                     complete.duration_ns))
        return RepairResult(mcap_path, True, complete.message_count, len(complete.chunks), 0,
                            '', None)
    tmp = mcap_path.with_name(mcap_path.stem + '.repair-tmp.mcap')
    try:
        with open(mcap_path, 'rb') as f:
            if f.read(8) != _MAGIC:
                raise LogError(f'{mcap_path}: cannot repair: not an MCAP file (bad magic)')
            f.seek(0)
            salvage = _Salvage(f, tmp)
            salvage.run()
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise LogError(f'{mcap_path}: cannot repair: {exc.strerror}') from None
    kept_backup = None
    if backup:
        kept_backup = mcap_path.with_name(mcap_path.name + '.broken')
        os.replace(mcap_path, kept_backup)
    os.replace(tmp, mcap_path)
    writer = salvage.writer
    if bag_dir is not None:
        write_bag_metadata(bag_dir, bag_metadata(mcap_path.name, writer.topic_entries(),
                                                 writer.start_ns,
                                                 writer.end_ns - writer.start_ns))
    return RepairResult(mcap_path, False, salvage.messages, salvage.chunks,
                        size - salvage.good_until, salvage.problem, kept_backup)


class _Salvage:
    """One lenient pass copying the readable records of ``f`` into a new log at ``out``."""

    def __init__(self, f, out: Path):
        self.f = f
        self.out = out
        self.writer: LogWriter | None = None
        self.schemas: dict[int, tuple[int, str]] = {}   # old id -> (new id, name)
        self.channels: dict[int, int] = {}               # old id -> new id
        self.messages = 0
        self.chunks = 0
        self.good_until = 8
        self.problem = ''

    def run(self) -> None:
        from mcap import records as rec
        from mcap.stream_reader import StreamReader

        size = os.fstat(self.f.fileno()).st_size
        records = StreamReader(self.f, emit_chunks=True, record_size_limit=size).records
        try:
            for r in records:
                if self.writer is None:
                    if not isinstance(r, rec.Header):
                        break
                    self.writer = LogWriter(self.out, bag=False, overwrite=True,
                                            library=r.library)
                elif isinstance(r, (rec.DataEnd, rec.Footer)):
                    break
                elif isinstance(r, rec.Chunk):
                    self._chunk(r)
                elif isinstance(r, rec.Metadata) and r.name != ROSBAG2_METADATA:
                    self.writer.add_metadata(r.name, r.metadata)
                else:
                    self._record(r)
                self.good_until = self.f.tell()
        except Exception as exc:  # the first record that does not parse ends the salvage
            self.problem = f'{" ".join(str(exc).split()) or type(exc).__name__} ' \
                           f'after byte {self.good_until}'
        if self.writer is None:
            raise LogError(f'{self.f.name}: cannot repair: no usable records')
        self.writer.close()

    def _chunk(self, chunk) -> None:
        from mcap.stream_reader import breakup_chunk
        try:
            inner = breakup_chunk(chunk, validate_crc=True)
        except Exception:  # CRC mismatch, bad compression, bad framing: drop the chunk
            self.problem = self.problem or f'skipped a damaged chunk after byte {self.good_until}'
            return
        for r in inner:
            self._record(r)
        self.chunks += 1

    def _record(self, r) -> None:
        from mcap import records as rec
        if isinstance(r, rec.Schema) and r.id not in self.schemas:
            self.schemas[r.id] = (self.writer.add_schema(r.name, r.encoding, r.data), r.name)
        elif isinstance(r, rec.Channel) and r.id not in self.channels:
            sid, name = self.schemas.get(r.schema_id, (0, ''))
            self.channels[r.id] = self.writer.add_channel(r.topic, sid, name, r.metadata,
                                                          r.message_encoding)
        elif isinstance(r, rec.Message) and r.channel_id in self.channels:
            self.writer.write(self.channels[r.channel_id], r.data, r.log_time, r.publish_time,
                              r.sequence)
            self.messages += 1
