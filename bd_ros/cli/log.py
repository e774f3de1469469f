"""bd-log: look at and repair MCAP logs.

``bd-log info <log>``    what a log holds: topics, counts, duration, stored configuration;
``bd-log repair <log>``  rebuild the summary, indexes and ``metadata.yaml`` of a truncated log
                         (after the recorder was killed), keeping the original as ``.broken``.

Exit status 0, or 2 with a one-line error for a bad log.
"""
from __future__ import annotations

import json
import sys
from typing import Sequence

from bd_ros import logio
from bd_ros.common import ArgumentParser


def info_text(reader: logio.LogReader) -> str:
    """Human-readable description of a log."""
    lines = [f'file:      {reader.path}' + (f'  (bag {reader.bag_dir})' if reader.bag_dir else ''),
             f'profile:   {reader.profile or "-"}; library: {reader.library or "-"}',
             f'duration:  {reader.duration_ns / 1e9:.3f} s '
             f'(log time {reader.start_ns} .. {reader.end_ns} ns)',
             f'messages:  {reader.message_count} in {len(reader.chunks)} chunks '
             f'({", ".join(sorted({c.compression or "none" for c in reader.chunks})) or "-"})']
    w = max([5] + [len(t.name) for t in reader.channels.values()])
    lines.append('')
    lines.append(f'{"topic":<{w}}  {"count":>7}  {"qos":<24}  type')
    for t in sorted(reader.channels.values(), key=lambda t: t.name):
        qos = ', '.join(sorted({f'{p.get("reliability")}/{p.get("durability")}'
                                for p in t.qos_profiles})) or '-'
        lines.append(f'{t.name:<{w}}  {t.count:>7}  {qos:<24}  {t.type_name}')
    meta = {k: v for k, v in reader.metadata.items() if k != 'rosbag2'}
    if meta:
        lines.append('')
        lines.append('metadata:')
        for name, values in meta.items():
            lines.append(f'  {name}:')
            for k, v in values.items():
                text = v if isinstance(v, str) else json.dumps(v)
                lines.append(f'    {k}: {text if len(text) <= 100 else text[:97] + "..."}')
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bd-log``."""
    p = ArgumentParser(prog='bd-log', description='Look at and repair bd_ros MCAP logs.')
    sub = p.add_subparsers(dest='command', required=True)
    s = sub.add_parser('info', help='what a log holds')
    s.add_argument('log', help='bag directory or .mcap file')
    s = sub.add_parser('repair', help='rebuild summary, indexes and metadata.yaml of a '
                                      'truncated log')
    s.add_argument('log', help='bag directory or .mcap file')
    s.add_argument('--no-backup', action='store_true',
                   help='do not keep the damaged original as <file>.broken')
    args = p.parse_args(argv)
    try:
        if args.command == 'info':
            print(info_text(logio.LogReader(args.log)))
        else:
            print(logio.repair(args.log, backup=not args.no_backup).summary())
    except logio.LogError as exc:
        print(f'bd-log: error: {exc}', file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head and the like
        return 0
    except OSError as exc:
        print(f'bd-log: error: {exc.filename}: {exc.strerror}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
