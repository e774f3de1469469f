"""``bd-sim --foxglove-port P``: the run played to the live view before its summary.

The robot (or cell) of the configuration and flags is stepped by the dynamics node's own tick
(:class:`~bd_ros.core.world.ticker.DynamicsTicker`, ``update_rate_hz`` ticks per simulated second,
noise and all), ``--view-speed`` simulated seconds per wall-clock second, and shown by
:class:`~bd_ros.view.foxglove_server.FoxgloveView` as the node shows it. A stamp is the
simulated time since the start plus 1 ns (the tick's clock starts above zero). The summary that
follows comes from bd-sim's own integrators, as without the view.
"""
from __future__ import annotations

import math
import sys
import time

from bd_ros.cli.sim_case import PROG, SI_FLAGS, UsageError
from bd_ros.view.cli_flags import check_view_port

__all__ = ['play_view', 'view_values']

_NS = 1_000_000_000


def view_values(args) -> dict:
    """The dynamics-node parameters of the run ``args`` asks for (config, then flags);
    ``ValueError`` (one line) for input the view cannot play."""
    from bd_ros import config
    from bd_ros.cli import sim_cell
    from bd_ros.cli.common import override_values, reject_flags
    reject_flags(args, ('dimensionless', 'compare', 'forcing_file', 'runs'),
                 '--foxglove-port cannot be combined with {flag} (the view plays one SI run as '
                 'the dynamics node would)', UsageError)
    if check_view_port(args.foxglove_port):
        raise UsageError(check_view_port(args.foxglove_port))
    if not args.view_speed > 0:
        raise UsageError(f'--view-speed must be > 0, got {args.view_speed!r}')
    if args.config and sim_cell.is_cell_config(args.config):
        return sim_cell._values(args)
    values = (config.load_params_file(args.config, 'dynamics_node') if args.config
              else config.defaults(config.DYNAMICS_PARAMS))
    override_values(values, args, SI_FLAGS, UsageError)
    return values


def play_view(args, duration_s: float) -> int:
    """Play ``duration_s`` simulated seconds of the run to the view; return the ticks run."""
    from bd_ros.core.world.ticker import DynamicsTicker
    from bd_ros.view.foxglove_server import FoxgloveView
    from bd_ros.view.scene import looks_of, snapshot_of
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f'--duration must be > 0 s, got {duration_s!r}')
    values = view_values(args)
    ticker = DynamicsTicker(values)
    view = FoxgloveView.for_values(looks_of(ticker.sim, ('robot',), values['base_frame_id']),
                                   values, args.foxglove_port, args.foxglove_host, 'bd-sim')
    period_ns = int(round(_NS / values['update_rate_hz']))
    end_ns = int(round(duration_s * _NS))
    print(f'{PROG}: live view on {view.url} (Foxglove: Open connection): '
          f'{duration_s:g} s at {args.view_speed:g}x', file=sys.stderr)
    ticks = 0
    try:
        wall0 = time.monotonic()
        # The ticker's first tick sets its time origin (at a clock time > 0): 1 ns, so that
        # a stamp is 1 ns more than the simulated time since the start.
        ticker.tick(1)
        t_ns = 0
        while t_ns < end_ns:
            t_ns = min(t_ns + period_ns, end_ns)
            ticker.tick(t_ns + 1)
            ticks += 1
            view.feed(ticker.sim, ticker.state_ns)
            lead = (t_ns / _NS) / args.view_speed - (time.monotonic() - wall0)
            if lead > 0:
                time.sleep(lead)
        view.show(snapshot_of(ticker.sim, ticker.state_ns))     # the end, due or not
    finally:
        view.close()
    return ticks
