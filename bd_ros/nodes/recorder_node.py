"""recorder_node: record the bd_ros topics into a rosbag2-compatible MCAP log.

Subscribes raw (bytes, no deserialisation) to the topics of parameter ``topics`` as they appear in
the graph (a periodic rescan picks up late ones), with a QoS compatible with every publisher, and
writes each message with its log time (node clock) and, where the message starts with a
``std_msgs/Header``, its header stamp as publish time. The file format, chunking and repair are
:mod:`bd_ros.logio`'s; this node only wires the graph to a :class:`~bd_ros.logio.LogWriter`.

The run's configuration goes into the log as MCAP metadata: the recorder's parameters and the
software version at start (``bd_ros.recorder``), the parameters of the nodes named in
``query_nodes`` as soon as they answer, and those read from ``run_config_file``
(``bd_ros.run_config.<node>``).

SIGINT/SIGTERM: messages already received are written, the file is finished, exit 0. An
unwritable output or bad parameter: one-line error at start, exit 2, nothing recorded.
"""
from __future__ import annotations

import datetime
import importlib
import os
import signal
import socket
import sys
import time

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from bd_ros import logio

DEFAULT_TOPICS = ['forcing', 'pose', 'twist', 'odom', 'heading_goal', 'course_goal', 'goal_pose',
                  '/diagnostics', 'heading_controller_node/status', '/clock']
DEFAULT_QUERY_NODES = ['dynamics_node', 'heading_controller_node']

_INFINITE_NS = 9223372036854775807


def _duration_dict(duration) -> dict[str, int]:
    ns = int(duration.nanoseconds)
    if ns >= _INFINITE_NS or ns < 0:
        return dict(logio.DURATION_INFINITE)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_to_dict(qos: QoSProfile) -> dict:
    """An rclpy ``QoSProfile`` in rosbag2's version-9 form (see logio.default_qos_profile)."""
    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def subscription_qos(offered: list[QoSProfile], depth: int) -> QoSProfile:
    """A QoS that matches every offered profile: reliable/transient-local only if all are."""
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE
                                     for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type`` (``ImportError`` if it is not installed)."""
    pkg, sub, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), name)
    except AttributeError:
        raise ImportError(f'{pkg}.{sub} has no {name}') from None


def type_hash_text(endpoint) -> str:
    h = getattr(endpoint, 'topic_type_hash', None)
    if h is None or getattr(h, 'version', -1) <= 0:
        return ''
    return f'RIHS{h.version:02d}_{bytes(h.value).hex()}'


class RecorderNode(Node):
    """Records topics to one log; see the module docstring.

    Raises ``logio.LogError`` or ``ValueError`` from the constructor when the output cannot be
    written or a parameter is invalid; nothing is subscribed then.
    """

    def __init__(self, **kwargs):
        super().__init__('recorder_node', **kwargs)
        p = self._declare_parameters()
        self._topics_wanted = [self.resolve_topic_name(t) for t in p['topics']]
        output = p['output'] or datetime.datetime.now().strftime('bd_run_%Y%m%d_%H%M%S')
        run_configs = self._read_run_config_file(p['run_config_file'])
        self._writer = logio.LogWriter(output, bag=p['output_format'] == 'bag',
                                       chunk_duration_s=p['chunk_duration_s'],
                                       chunk_size_bytes=p['chunk_size_bytes'],
                                       compression=p['compression'])
        self._params = p
        self._writer.add_metadata(logio.RECORDER_METADATA, {
            'software': 'bd_ros', 'software_version': logio.software_version(),
            'ros_distro': os.environ.get('ROS_DISTRO', 'jazzy'),
            'rmw_implementation': rclpy.get_rmw_implementation_identifier(),
            'host': socket.gethostname(),
            'started': datetime.datetime.now(datetime.timezone.utc).isoformat(),
            'node': self.get_fully_qualified_name(),
            'parameters': p, 'topics_resolved': self._topics_wanted,
        })
        for node_name, values in run_configs.items():
            self._writer.add_metadata(logio.RUN_CONFIG_PREFIX + node_name,
                                      {'source': 'file:' + p['run_config_file'], **values})
        sim_time = self.get_parameter('use_sim_time').value
        self._now_ns = (lambda: self.get_clock().now().nanoseconds) if sim_time else time.time_ns
        self._recording: dict[str, object] = {}
        self._recorded_types: dict[str, str] = {}
        self._reported: set[str] = set()
        self._queries: dict[str, dict] = {}
        for name in p['query_nodes']:
            fq = name if name.startswith('/') else \
                (self.get_namespace().rstrip('/') + '/' + name)
            self._queries[fq] = {'state': 'waiting'}
        # Timers on the steady clock: under use_sim_time they must run while /clock is silent.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._tick_timer = self.create_timer(0.1, self._writer.tick, clock=steady)
        self._rescan_timer = self.create_timer(p['rescan_period_s'], self._rescan, clock=steady)
        self.get_logger().info(
            f'recording to {self._writer.bag_dir or self._writer.path} '
            f'({p["output_format"]}); topics: {", ".join(self._topics_wanted)}')
        self._rescan()

    def _declare_parameters(self) -> dict:
        def desc(text, ptype, **extra):
            return ParameterDescriptor(description=text, type=ptype, read_only=True, **extra)
        decls = [
            ('topics', DEFAULT_TOPICS,
             desc('topics to record (relative names resolve in the node namespace); a topic '
                  'appearing late is picked up by the rescan',
                  ParameterType.PARAMETER_STRING_ARRAY)),
            ('output', '', desc('bag directory (or .mcap file with output_format mcap); '
                                'default bd_run_<date>_<time> in the working directory',
                                ParameterType.PARAMETER_STRING)),
            ('output_format', 'bag', desc('bag: rosbag2 directory with metadata.yaml; '
                                          'mcap: a bare .mcap file',
                                          ParameterType.PARAMETER_STRING,
                                          additional_constraints='bag | mcap')),
            ('chunk_duration_s', 1.0, desc('longest chunk, s: at most this much data is lost '
                                           'when the recorder is killed',
                                           ParameterType.PARAMETER_DOUBLE,
                                           floating_point_range=[FloatingPointRange(
                                               from_value=0.01, to_value=60.0)])),
            ('chunk_size_bytes', 4 << 20, desc('largest uncompressed chunk, bytes',
                                               ParameterType.PARAMETER_INTEGER,
                                               integer_range=[IntegerRange(
                                                   from_value=1024, to_value=1 << 30)])),
            ('compression', 'zstd', desc('chunk compression', ParameterType.PARAMETER_STRING,
                                         additional_constraints='zstd | lz4 | none')),
            ('rescan_period_s', 0.5, desc('period of the graph rescan for new topics, s',
                                          ParameterType.PARAMETER_DOUBLE,
                                          floating_point_range=[FloatingPointRange(
                                              from_value=0.05, to_value=60.0)])),
            ('queue_depth', 1000, desc('subscription history depth, messages',
                                       ParameterType.PARAMETER_INTEGER,
                                       integer_range=[IntegerRange(from_value=1,
                                                                   to_value=100000)])),
            ('run_config_file', '', desc('parameter YAML (--params-file form) the robot nodes '
                                         'were started with; stored in the log',
                                         ParameterType.PARAMETER_STRING)),
            ('query_nodes', DEFAULT_QUERY_NODES,
             desc('nodes whose parameters are asked for and stored in the log',
                  ParameterType.PARAMETER_STRING_ARRAY)),
        ]
        try:
            for name, default, d in decls:
                self.declare_parameter(name, default, d)
        except ParameterException as exc:
            raise ValueError(str(exc).splitlines()[0]) from None
        p = {name: self.get_parameter(name).value for name, _, _ in decls}
        if p['output_format'] not in ('bag', 'mcap'):
            raise ValueError(f'output_format: must be bag or mcap, got {p["output_format"]!r}')
        if p['compression'] not in ('zstd', 'lz4', 'none'):
            raise ValueError(f'compression: must be zstd, lz4 or none, got {p["compression"]!r}')
        p['topics'] = list(p['topics'])
        p['query_nodes'] = [n for n in p['query_nodes'] if n]
        if not p['topics'] or not all(p['topics']):
            raise ValueError('topics: must be a non-empty list of topic names')
        return p

    @staticmethod
    def _read_run_config_file(path: str) -> dict[str, dict]:
        if not path:
            return {}
        from bd_ros import config
        out = {}
        for node_name in config.NODE_SCHEMAS:
            try:
                out[node_name] = config.load_params_file(path, node_name)
            except ValueError as exc:
                if 'no section for' in str(exc):
                    continue
                raise ValueError(f'run_config_file: {exc}') from None
        if not out:
            raise ValueError(f'run_config_file: {path} has parameters for none of '
                             f'{", ".join(config.NODE_SCHEMAS)}')
        return out

    # graph

    def _rescan(self) -> None:
        present = dict(self.get_topic_names_and_types())
        for topic in self._topics_wanted:
            if topic in self._reported or topic not in present:
                continue
            if topic in self._recording:
                others = sorted(set(present[topic]) - {self._recorded_types[topic]})
                if others:
                    self._report(topic + ' as ' + ', '.join(others),
                                 f'the topic is also published with another type; only '
                                 f'{self._recorded_types[topic]} is recorded')
                    self._reported.add(topic)
                continue
            self._try_subscribe(topic, present[topic])
        self._query_parameters()

    def _report(self, topic: str, why: str) -> None:
        self._reported.add(topic)
        self.get_logger().warning(f'not recording {topic}: {why}')

    def _try_subscribe(self, topic: str, types: list[str]) -> None:
        if len(types) != 1:
            self._report(topic, f'published with several types: {", ".join(types)}')
            return
        publishers = self.get_publishers_info_by_topic(topic)
        if not publishers:
            return  # only subscribers so far: the QoS to use is not known yet
        type_name = types[0]
        try:
            definition = logio.message_definition(type_name)
            cls = message_class(type_name)
        except (LookupError, ImportError, ValueError) as exc:
            self._report(topic, f'cannot resolve type {type_name}: {exc}')
            return
        offered = [e.qos_profile for e in publishers]
        cid = self._writer.add_topic(topic, type_name, definition=definition,
                                     qos_profiles=[qos_profile_to_dict(q) for q in offered],
                                     type_hash=type_hash_text(publishers[0]))
        qos = subscription_qos(offered, self._params['queue_depth'])
        self._recorded_types[topic] = type_name
        self._recording[topic] = self.create_subscription(
            cls, topic, self._make_callback(cid, logio.has_header(definition)), qos, raw=True)
        self.get_logger().info(
            f'recording {topic} [{type_name}] {qos.reliability.name.lower()}/'
            f'{qos.durability.name.lower()}')

    def _make_callback(self, channel_id: int, with_header: bool):
        write, now_ns = self._writer.write, self._now_ns
        if with_header:
            stamp_ns = logio.header_stamp_ns

            def callback(data: bytes) -> None:
                t = now_ns()
                stamp = stamp_ns(data)
                write(channel_id, data, t, t if stamp is None else stamp)
        else:
            def callback(data: bytes) -> None:
                write(channel_id, data, now_ns())
        return callback

    # run configuration from the nodes themselves

    def _query_parameters(self) -> None:
        for fq, q in self._queries.items():
            if q['state'] == 'waiting':
                if 'list' not in q:
                    q['list'] = self.create_client(ListParameters, fq + '/list_parameters')
                    q['get'] = self.create_client(GetParameters, fq + '/get_parameters')
                if q['list'].service_is_ready() and q['get'].service_is_ready():
                    q['state'] = 'listing'
                    fut = q['list'].call_async(ListParameters.Request())
                    fut.add_done_callback(lambda f, fq=fq: self._on_list(fq, f))

    def _on_list(self, fq: str, future) -> None:
        q = self._queries[fq]
        result = future.result()
        if result is None:
            q['state'] = 'waiting'
            return
        q['names'] = list(result.result.names)
        q['state'] = 'getting'
        fut = q['get'].call_async(GetParameters.Request(names=q['names']))
        fut.add_done_callback(lambda f, fq=fq: self._on_get(fq, f))

    def _on_get(self, fq: str, future) -> None:
        q = self._queries[fq]
        result = future.result()
        if result is None or self._writer.closed:
            q['state'] = 'waiting'
            return
        values = {}
        for name, value in zip(q['names'], result.values):
            try:
                values[name] = parameter_value_to_python(value)
            except Exception:  # an unset or unknown parameter type: record its absence
                values[name] = None
        values = {k: list(v) if isinstance(v, (tuple, list)) or hasattr(v, 'tolist') else v
                  for k, v in values.items()}
        self._writer.add_metadata(logio.RUN_CONFIG_PREFIX + fq.rsplit('/', 1)[-1],
                                  {'source': 'query:' + fq, **values})
        q['state'] = 'done'
        self.get_logger().info(f'stored the parameters of {fq} in the log')

    # shutdown

    @property
    def messages_written(self) -> int:
        return sum(self._writer.message_counts.values())

    def close(self) -> None:
        """Finish the log (idempotent) and say what it holds."""
        if self._writer.closed:
            return
        for timer in (self._tick_timer, self._rescan_timer):
            timer.cancel()
        for sub in list(self._recording.values()):
            self.destroy_subscription(sub)
        self._writer.close()
        counts = self._writer.message_counts
        missing = [t for t in self._topics_wanted
                   if t not in self._recording and t not in self._reported]
        self.get_logger().info(
            f'wrote {sum(counts.values())} messages on {len(counts)} topics to '
            f'{self._writer.bag_dir or self._writer.path}'
            + (f'; never seen: {", ".join(missing)}' if missing else ''))


def _make_executor():
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    except ImportError:  # older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()


USAGE = """usage: recorder_node [--help] [--ros-args -p NAME:=VALUE ...]

Record the bd_ros topics into an MCAP log until SIGINT/SIGTERM (exit 0; 2 for an unwritable
output or a bad parameter). Parameters (read-only, set with -p):
  topics            string[]  topics to record; default: {topics}
  output            string    bag directory or .mcap file; default bd_run_<date>_<time>
  output_format     string    bag (directory with metadata.yaml) | mcap (bare file)
  chunk_duration_s  double    longest chunk, s (at most this much lost on SIGKILL); default 1.0
  chunk_size_bytes  integer   largest uncompressed chunk; default 4194304
  compression       string    zstd | lz4 | none
  rescan_period_s   double    graph rescan period for late topics, s; default 0.5
  queue_depth       integer   subscription history depth; default 1000
  run_config_file   string    --params-file YAML of the robot nodes, stored in the log
  query_nodes       string[]  nodes whose parameters are stored; default: {nodes}
Repair a log of a killed recorder with: bd-log repair <log>
"""


def main(args=None) -> int:
    """Entry point: record until SIGINT/SIGTERM, then finish the file; exit status 0 or 2."""
    from rclpy.utilities import remove_ros_args
    plain = remove_ros_args(sys.argv if args is None else args)[1:]
    if '-h' in plain or '--help' in plain:
        print(USAGE.format(topics=', '.join(DEFAULT_TOPICS),
                           nodes=', '.join(DEFAULT_QUERY_NODES)), end='')
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    try:
        node = RecorderNode()
    except (logio.LogError, ValueError) as exc:
        print(f'recorder_node: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = _make_executor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        # Take what the middleware already holds before closing: a stop loses no message
        # that was delivered.
        quiet, deadline = 0, time.monotonic() + 2.0
        while quiet < 3 and time.monotonic() < deadline and rclpy.ok():
            before = node.messages_written
            executor.spin_once(timeout_sec=0.02)
            quiet = quiet + 1 if node.messages_written == before else 0
    finally:
        node.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
