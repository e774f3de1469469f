"""MCAP logs of bd_ros runs, as rosbag2 writes them, readable without ROS.

- :mod:`~bd_ros.logio.schemas`: message definitions (``ros2msg`` text), header stamps;
- :mod:`~bd_ros.logio.qos`: QoS profiles in rosbag2's form and the rule for matching them;
- :mod:`~bd_ros.logio.metadata`: the run's configuration as MCAP metadata records;
- :mod:`~bd_ros.logio.bag`: the bag directory and its ``metadata.yaml``;
- :mod:`~bd_ros.logio.writer`: :class:`LogWriter` (on the ``mcap`` library's writer);
- :mod:`~bd_ros.logio.reader`: :class:`LogReader` (on the ``mcap`` library's readers, strict);
- :mod:`~bd_ros.logio.decoding`: CDR to plain values (``mcap-ros2-support``'s decoder);
- :mod:`~bd_ros.logio.repair`: :func:`repair` of a truncated log.

No rclpy anywhere here: messages are bytes, QoS profiles dicts, and decoding uses the schemas
stored in the log itself.
"""
from bd_ros.logio.bag import bag_metadata, resolve_log_path
from bd_ros.logio.errors import LogError
from bd_ros.logio.metadata import (RECORDER_METADATA, ROSBAG2_METADATA, RUN_CONFIG_PREFIX,
                                   decode_metadata, encode_metadata, software_version)
from bd_ros.logio.qos import (DURATION_INFINITE, default_qos_profile, matching_policies,
                              parse_qos_profiles, qos_profiles_yaml)
from bd_ros.logio.reader import ChunkInfo, LogMessage, LogReader, TopicInfo
from bd_ros.logio.repair import RepairResult, repair
from bd_ros.logio.schemas import has_header, header_stamp_ns, message_definition
from bd_ros.logio.writer import LogWriter

__all__ = [
    'LogError', 'LogWriter', 'LogReader', 'LogMessage', 'TopicInfo', 'ChunkInfo',
    'RepairResult', 'message_definition', 'has_header', 'header_stamp_ns', 'qos_profiles_yaml',
    'parse_qos_profiles', 'default_qos_profile', 'matching_policies', 'encode_metadata',
    'decode_metadata', 'software_version', 'repair', 'resolve_log_path', 'bag_metadata',
    'RECORDER_METADATA', 'RUN_CONFIG_PREFIX', 'ROSBAG2_METADATA', 'DURATION_INFINITE',
]
