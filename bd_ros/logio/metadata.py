"""The run's description stored in a log: MCAP metadata records and the software version.

bd_ros stores its settings as MCAP metadata records named ``bd_ros.*``: the recorder's own
(:data:`RECORDER_METADATA`) and each node's parameters (:data:`RUN_CONFIG_PREFIX` + node name).
MCAP metadata values are strings; :func:`encode_metadata` stores any other value as JSON.
"""
from __future__ import annotations

import json
import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Mapping

__all__ = ['RECORDER_METADATA', 'RUN_CONFIG_PREFIX', 'ROSBAG2_METADATA', 'encode_metadata',
           'decode_metadata', 'software_version']

#: Name of the metadata record with the recorder's own settings and the software version.
RECORDER_METADATA = 'bd_ros.recorder'
#: Prefix of the metadata records holding a node's parameters: ``bd_ros.run_config.<node>``.
RUN_CONFIG_PREFIX = 'bd_ros.run_config.'
#: rosbag2's own metadata record (a copy of ``metadata.yaml``), written at close.
ROSBAG2_METADATA = 'rosbag2'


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
        return version('bd_ros')
    except PackageNotFoundError:
        pass
    xml = Path(__file__).resolve().parents[2] / 'package.xml'
    try:
        m = re.search(r'<version>([^<]+)</version>', xml.read_text(encoding='utf-8'))
        if m:
            return m.group(1).strip()
    except OSError:
        pass
    return 'unknown'
