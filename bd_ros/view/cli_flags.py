"""The live view's command-line flags, one definition for every tool that serves it."""
from __future__ import annotations

__all__ = ['add_view_flags', 'check_view_port']


def add_view_flags(parser, what: str) -> None:
    """``--foxglove-port`` and ``--foxglove-host`` on an argparse parser or group; ``what``
    says what the view shows (e.g. 'the replayed robots')."""
    parser.add_argument('--foxglove-port', type=int, default=0, metavar='P',
                        help=f'live view: serve {what} to the Foxglove app on TCP port P '
                             '(0 = off, the default; the app\'s default is 8765); needs the '
                             'extra bd_ros[view]')
    parser.add_argument('--foxglove-host', default='127.0.0.1', metavar='H',
                        help='live view: address it listens on (default 127.0.0.1, this '
                             'machine only; 0.0.0.0 opens it to every network interface)')


def check_view_port(port: int) -> str | None:
    """Why ``port`` is not a valid ``--foxglove-port`` (None: it is)."""
    if not 0 <= port <= 65535:
        return f'--foxglove-port must be in [0, 65535], got {port}'
    return None
