"""replay_node: republish a recorded log with its QoS and timing, like ``ros2 bag play``.

``replay_node <log> [--rate R] [--loop] [--start-offset S] [--topics T ...] [--clock [HZ]]
[--foxglove-port P [--foxglove-host H]]``

Each topic gets a publisher with the reliability and durability it was recorded with, and the
messages go out as the recorded bytes at their recorded log-time spacing divided by ``--rate``,
paced on the steady clock (the replay defines time; with ``--clock`` it also publishes
``/clock`` from the log time so that nodes with ``use_sim_time`` follow the log). A progress line
goes to stderr; the exit status is 0 at the end (or on SIGINT/SIGTERM) and 2 for a bad log or
bad arguments, with a one-line message.

With ``--foxglove-port`` the replayed robots are also served to the Foxglove app, as the
dynamics node's ``foxglove_port`` does (:class:`bd_ros.nodes.view_glue.ReplayView`).

The log is read and checked completely (:class:`bd_ros.logio.LogReader`) before anything is
published: :func:`load` is that step, usable without starting ROS.
"""
from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from typing import Sequence

from bd_ros import logio
from bd_ros.common import ArgumentParser
from bd_ros.view.cli_flags import add_view_flags, check_view_port

#: Replayed publishers keep at least this many messages, so fast replays lose none.
MIN_REPLAY_DEPTH = 100
#: The last part of each wait that is spun rather than slept, s.
SPIN_S = 0.0002


@dataclasses.dataclass
class ReplaySource:
    """A checked log and what to replay from it."""

    reader: logio.LogReader
    topics: list[logio.TopicInfo]
    classes: dict[str, type]
    start_ns: int           # log time where replay starts (log start + start offset)
    end_ns: int
    message_count: int      # per pass


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Parse the non-ROS arguments (``argv`` without the program name)."""
    p = ArgumentParser(prog='replay_node', description='Republish a bd_ros / rosbag2 MCAP log.')
    p.add_argument('log', help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (> 0)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until stopped')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='skip the first S seconds of the log')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='replay only these topics (default: all)')
    p.add_argument('--clock', type=float, nargs='?', const=100.0, default=None, metavar='HZ',
                   help='publish /clock from the log time at HZ (default 100 Hz)')
    p.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                   help='wait up to S seconds for a subscriber on every topic before starting')
    p.add_argument('--quiet', action='store_true', help='no progress line')
    add_view_flags(p, 'the replayed robots')
    args = p.parse_args(list(argv))
    if check_view_port(args.foxglove_port):
        p.error(check_view_port(args.foxglove_port))
    if not args.rate > 0 or args.rate == float('inf'):
        p.error(f'--rate must be > 0, got {args.rate}')
    if not args.start_offset >= 0:
        p.error(f'--start-offset must be >= 0, got {args.start_offset}')
    if args.clock is not None and not args.clock > 0:
        p.error(f'--clock must be > 0 Hz, got {args.clock}')
    return args


def _normalise(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def load(args: argparse.Namespace) -> ReplaySource:
    """Open and check the log and resolve the topics to replay; ``LogError`` if impossible."""
    from bd_ros.nodes.messages import message_class
    reader = logio.LogReader(args.log)
    if args.topics:
        wanted = [_normalise(t) for t in args.topics]
        unknown = [t for t in wanted if t not in reader.topics]
        if unknown:
            raise logio.LogError(f'{reader.path}: no topic {", ".join(unknown)} in the log '
                                 f'(it has {", ".join(sorted(reader.topics)) or "none"})')
    else:
        wanted = sorted(reader.topics)
    if args.clock is not None and '/clock' in wanted:
        wanted.remove('/clock')  # the replay's own /clock replaces the recorded one
    topics, classes = [], {}
    for name in wanted:
        info = reader.topics[name]
        if info.message_encoding != 'cdr':
            raise logio.LogError(f'{reader.path}: topic {name} is {info.message_encoding!r}, '
                                 'only cdr can be replayed')
        try:
            classes[name] = message_class(info.type_name)
        except (ImportError, ValueError) as exc:
            raise logio.LogError(f'{reader.path}: topic {name}: type {info.type_name!r} is not '
                                 f'installed ({exc})') from None
        topics.append(info)
    start = reader.start_ns + int(round(args.start_offset * 1e9))
    if reader.message_count and start > reader.end_ns:
        raise logio.LogError(f'{reader.path}: --start-offset {args.start_offset:g} s is past '
                             f'the end of the log ({reader.duration_ns / 1e9:.3f} s)')
    names = {t.name for t in topics}
    count = sum(1 for m in reader.messages(names, start_ns=start))
    return ReplaySource(reader, topics, classes, start, reader.end_ns, count)


def replay_qos(profiles: Sequence[dict]):
    """Publisher QoS from the recorded offered profiles (:func:`bd_ros.nodes.qos.matching_qos`),
    keeping at least :data:`MIN_REPLAY_DEPTH` messages."""
    from bd_ros.nodes.qos import matching_qos
    depth = max([MIN_REPLAY_DEPTH] + [int(p.get('depth') or 0) for p in profiles])
    return matching_qos(profiles, depth)


class _Progress:
    def __init__(self, total_s: float, quiet: bool):
        self.total_s = total_s
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.next = 0.0

    def show(self, t_s: float, count: int, final: bool = False) -> None:
        now = time.monotonic()
        if self.quiet or (not final and now < self.next):
            return
        self.next = now + (0.2 if self.tty else 1.0)
        pct = 100.0 * t_s / self.total_s if self.total_s > 0 else 100.0
        line = f'replay: {t_s:8.2f} / {self.total_s:.2f} s ({pct:5.1f}%), {count} messages'
        if self.tty:
            sys.stderr.write('\r' + line + ('\n' if final else ''))
        else:
            sys.stderr.write(line + '\n')
        sys.stderr.flush()


class ReplayNode:
    """Publishers for a :class:`ReplaySource` and the paced publishing loop."""

    def __init__(self, source: ReplaySource, args: argparse.Namespace):
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.source = source
        self.args = args
        self.node = Node('replay_node')
        self.publishers = {t.name: self.node.create_publisher(source.classes[t.name], t.name,
                                                              replay_qos(t.qos_profiles))
                           for t in source.topics}
        self.clock_pub = None
        if args.clock is not None:
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self.clock_pub = self.node.create_publisher(
                Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.stopped = False
        self.view = None

    def start_view(self) -> None:
        """The live view of ``--foxglove-port`` (``ViewError`` if it cannot start)."""
        from bd_ros import config
        from bd_ros.forcing_replay import ReplayError, logged_values
        from bd_ros.nodes.view_glue import ReplayView
        try:
            values, _ = logged_values(self.source.reader.path, self.source.reader)
        except ReplayError as exc:
            self.node.get_logger().warning(f'{exc}; the view draws the default robot')
            values = config.defaults(config.DYNAMICS_PARAMS)
        self.view = ReplayView(values, self.args.foxglove_port, self.args.foxglove_host)
        self._view_topics = {self.view.pose_topic, '/forcing_applied', *self.view.goal_topics}
        self.node.get_logger().info(f'live view on {self.view.view.url} (view only)')

    def _to_view(self, topic: str, data: bytes) -> None:
        if topic in self._view_topics:
            from rclpy.serialization import deserialize_message
            self.view.on_message(topic, deserialize_message(data, self.source.classes[topic]))

    def wait_for_subscribers(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.stopped and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return
            time.sleep(0.01)
        missing = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
        if missing and not self.stopped:
            self.node.get_logger().warning(f'no subscriber on {", ".join(missing)}; '
                                           'replaying anyway')

    def _publish_clock(self, log_ns: int) -> None:
        # Never backwards: a late message must not pull the clock behind a periodic tick.
        log_ns = max(int(log_ns), self._last_clock_ns)
        self._last_clock_ns = log_ns
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(log_ns, 1_000_000_000)
        self.clock_pub.publish(msg)

    def _sleep_until(self, target: float, wall0: float, log0: int, until_ns: int) -> None:
        """Sleep to the wall time ``target``, publishing /clock meanwhile.

        Sleeps to within ``SPIN_S`` of the target and spins the rest: ``time.sleep`` wakes
        late, the short spin takes that lateness out for little CPU (``bench/bench_recorder.py``
        measures the interval error). The periodic /clock never passes ``until_ns``, the log
        time of the message waited for: a replay woken late (a loaded machine) would otherwise
        publish a time beyond that message, or beyond the end of the log after the last one.
        """
        period = 1.0 / self.args.clock if self.clock_pub else None
        while not self.stopped:
            now = time.monotonic()
            if self.clock_pub and now >= self._next_clock:
                self._publish_clock(min(log0 + (now - wall0) * self.args.rate * 1e9, until_ns))
                self._next_clock = now + period
            left = target - now
            if left <= 0:
                return
            nap = left - SPIN_S
            if self.clock_pub:
                nap = min(nap, self._next_clock - now)
            if nap > 0:
                time.sleep(nap)

    def play(self) -> int:
        """Publish every pass (one, or until stopped with ``--loop``); return messages sent."""
        src, rate = self.source, self.args.rate
        names = set(self.publishers)
        progress = _Progress((src.end_ns - src.start_ns) / 1e9, self.args.quiet)
        sent = 0
        self._next_clock = 0.0
        self._last_clock_ns = 0
        while not self.stopped:
            wall0 = None
            for m in src.reader.messages(names, start_ns=src.start_ns):
                if wall0 is None:  # the schedule starts when the first message is at hand
                    wall0 = time.monotonic() - (m.log_time_ns - src.start_ns) / 1e9 / rate
                    if self.clock_pub:
                        self._last_clock_ns = 0
                target = wall0 + (m.log_time_ns - src.start_ns) / 1e9 / rate
                self._sleep_until(target, wall0, src.start_ns, m.log_time_ns)
                if self.stopped:
                    break
                if self.clock_pub:
                    self._publish_clock(m.log_time_ns)
                self.publishers[m.topic].publish(m.data)
                if self.view is not None:
                    self._to_view(m.topic, m.data)
                sent += 1
                progress.show((m.log_time_ns - src.start_ns) / 1e9, sent)
            if not self.args.loop or src.message_count == 0:
                break
        progress.show((src.end_ns - src.start_ns) / 1e9, sent, final=True)
        from rclpy.duration import Duration
        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(seconds=2))
        return sent


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``replay_node <log> [options] [--ros-args ...]``; exit status 0 or 2."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    full = list(sys.argv if argv is None else ['replay_node', *argv])
    try:
        args = parse_args(remove_ros_args(full)[1:])
    except SystemExit as exc:  # --help, or a bad argument (its one line already printed)
        return 0 if exc.code in (0, None) else 2
    try:
        source = load(args)
    except logio.LogError as exc:
        print(f'replay_node: error: {exc}', file=sys.stderr)
        return 2
    rclpy.init(args=full, signal_handler_options=SignalHandlerOptions.NO)
    replay = ReplayNode(source, args)
    if args.foxglove_port:
        from bd_ros.view.foxglove_server import ViewError
        try:
            replay.start_view()
        except ViewError as exc:
            print(f'replay_node: error: {exc}', file=sys.stderr)
            replay.node.destroy_node()
            rclpy.try_shutdown()
            return 2

    def stop(*_):
        replay.stopped = True
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        if args.wait_for_subscribers > 0:
            replay.wait_for_subscribers(args.wait_for_subscribers)
        sent = replay.play()
        if not args.quiet:
            print(f'replay: {"stopped" if replay.stopped else "done"}: {sent} messages',
                  file=sys.stderr)
    except logio.LogError as exc:
        print(f'replay_node: error: {exc}', file=sys.stderr)
        return 2
    finally:
        if replay.view is not None:
            replay.view.close()
        replay.node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
