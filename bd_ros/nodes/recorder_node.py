"""recorder_node: record the bd_ros topics into a rosbag2-compatible MCAP log.

Subscribes raw (bytes, no deserialisation) to the topics of parameter ``topics`` as they appear in
the graph (a periodic rescan picks up late ones; an entry ``re:REGEX`` stands for every topic whose
fully qualified name matches, such as all the robots of a cell), with a QoS compatible with every
publisher, and writes each message with its log time (node clock) and, where the message starts with a
``std_msgs/Header``, its header stamp as publish time. The file format, chunking and repair are
:mod:`bd_ros.logio`'s; this node only wires the graph to a :class:`~bd_ros.logio.LogWriter`.

The run's configuration goes into the log as MCAP metadata: the recorder's parameters and the
software version at start (``bd_ros.recorder``), the parameters of the nodes named in
``query_nodes`` as soon as they answer, and those read from ``run_config_file``
(``bd_ros.run_config.<node>``).

Its parameters (all read-only) are declared from :data:`bd_ros.config.RECORDER_PARAMS`, the
package's one schema, like every node's.

SIGINT/SIGTERM: messages already received are written, the file is finished, exit 0. An
unwritable output or bad parameter: one-line error at start, exit 2, nothing recorded.
"""
from __future__ import annotations

import datetime
import os
import re
import signal
import socket
import sys
import time

import rclpy
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.signals import SignalHandlerOptions

from bd_ros import config, logio
from bd_ros.nodes.common import declare_from_schema, schema_help
from bd_ros.nodes.messages import message_class
from bd_ros.nodes.qos import matching_qos, qos_profile_to_dict

DEFAULT_TOPICS = list(config.RECORDER_DEFAULT_TOPICS)
DEFAULT_QUERY_NODES = list(config.RECORDER_DEFAULT_QUERY_NODES)

#: A ``topics`` entry starting with this is a regular expression, matched against the whole
#: fully qualified name of every topic in the graph (``re:/cell/.*`` records everything under
#: ``/cell``, each robot of a cell included, without naming them).
TOPIC_PATTERN_PREFIX = 're:'
#: s without an answer to a parameter query before it is sent again (see _query_parameters).
QUERY_RESEND_S = 3.0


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
        self._topics_wanted = [self.resolve_topic_name(t) for t in p['topics']
                               if not t.startswith(TOPIC_PATTERN_PREFIX)]
        self._topic_patterns = [re.compile(t[len(TOPIC_PATTERN_PREFIX):]) for t in p['topics']
                                if t.startswith(TOPIC_PATTERN_PREFIX)]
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
        """Declare the parameters of :data:`~bd_ros.config.RECORDER_PARAMS` (all read-only);
        return their values, checked (``ValueError`` naming the broken rule)."""
        p = declare_from_schema(self, config.RECORDER_PARAMS)
        for spec in config.RECORDER_PARAMS:
            if spec.type is list and p[spec.name] is None:
                p[spec.name] = []       # rclpy gives `-p name:=[]` no type: an empty list
        if p['output_format'] not in ('bag', 'mcap'):
            raise ValueError(f'output_format: must be bag or mcap, got {p["output_format"]!r}')
        if p['compression'] not in ('zstd', 'lz4', 'none'):
            raise ValueError(f'compression: must be zstd, lz4 or none, got {p["compression"]!r}')
        p = config.validate_values(config.RECORDER_PARAMS, p)
        p['query_nodes'] = [n for n in p['query_nodes'] if n]
        if not p['topics'] or not all(p['topics']):
            raise ValueError('topics: must be a non-empty list of topic names')
        for t in p['topics']:
            if t.startswith(TOPIC_PATTERN_PREFIX):
                try:
                    re.compile(t[len(TOPIC_PATTERN_PREFIX):])
                except re.error as exc:
                    raise ValueError(f'topics: {t!r} is not a regular expression: {exc}') \
                        from None
        return p

    @staticmethod
    def _read_run_config_file(path: str) -> dict[str, dict]:
        if not path:
            return {}
        robot_nodes = [n for n in config.NODE_SCHEMAS if n != 'recorder_node']
        out = {}
        for node_name in robot_nodes:
            try:
                out[node_name] = config.load_params_file(path, node_name)
            except ValueError as exc:
                if 'no section for' in str(exc):
                    continue
                raise ValueError(f'run_config_file: {exc}') from None
        if not out:
            raise ValueError(f'run_config_file: {path} has parameters for none of '
                             f'{", ".join(robot_nodes)}')
        return out

    # graph

    def _rescan(self) -> None:
        present = dict(self.get_topic_names_and_types())
        wanted = list(self._topics_wanted)
        if self._topic_patterns:
            wanted += sorted(t for t in present if t not in wanted
                             and any(pat.fullmatch(t) for pat in self._topic_patterns))
        for topic in wanted:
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
        offered = [qos_profile_to_dict(e.qos_profile) for e in publishers]
        cid = self._writer.add_topic(topic, type_name, definition=definition,
                                     qos_profiles=offered,
                                     type_hash=type_hash_text(publishers[0]))
        qos = matching_qos(offered, self._params['queue_depth'])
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
            if q['state'] in ('listing', 'getting') and \
                    time.monotonic() - q['sent'] > QUERY_RESEND_S:
                # Fast DDS drops a response sent before the server has matched our response
                # reader ("client will not receive response"): ask again from the start.
                q['list' if q['state'] == 'listing' else 'get'].remove_pending_request(
                    q['future'])
                q['state'] = 'waiting'
            if q['state'] == 'waiting':
                if 'list' not in q:
                    q['list'] = self.create_client(ListParameters, fq + '/list_parameters')
                    q['get'] = self.create_client(GetParameters, fq + '/get_parameters')
                if q['list'].service_is_ready() and q['get'].service_is_ready():
                    q['state'] = 'listing'
                    q['sent'] = time.monotonic()
                    q['future'] = fut = q['list'].call_async(ListParameters.Request())
                    fut.add_done_callback(lambda f, fq=fq: self._on_list(fq, f))

    def _on_list(self, fq: str, future) -> None:
        q = self._queries[fq]
        result = future.result()
        if result is None:
            q['state'] = 'waiting'
            return
        q['names'] = list(result.result.names)
        q['state'] = 'getting'
        q['sent'] = time.monotonic()
        q['future'] = fut = q['get'].call_async(GetParameters.Request(names=q['names']))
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
output or a bad parameter). All parameters are read-only.
{parameters}
Repair a log of a killed recorder with: bd-log repair <log>
"""


def main(args=None) -> int:
    """Entry point: record until SIGINT/SIGTERM, then finish the file; exit status 0 or 2."""
    from rclpy.utilities import remove_ros_args
    plain = remove_ros_args(sys.argv if args is None else args)[1:]
    if '-h' in plain or '--help' in plain:
        print(USAGE.format(parameters=schema_help(config.RECORDER_PARAMS)), end='')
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
