"""A minimal Foxglove WebSocket client for tests: what the Foxglove app does on "Open
connection", with the ``websockets`` package.

It reads ``serverInfo`` and the advertised channels, subscribes, and decodes each binary
message-data frame by its channel's encoding: protobuf with the ``FileDescriptorSet`` the server
advertises (``google.protobuf``; no generated code), JSON as JSON.
"""
from __future__ import annotations

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

#: The subprotocol foxglove-sdk's server speaks (0.30: the SDK's own name for the Foxglove
#: WebSocket protocol; the handshake fails without it).
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
_MESSAGE_DATA = 0x01


def _decoder(channel: dict):
    """A function of the payload bytes giving the message, for one advertised channel: a dict
    (JSON) or a protobuf message of the advertised schema."""
    if channel['encoding'] == 'json':
        return lambda data: json.loads(data)
    assert channel['encoding'] == 'protobuf', channel
    assert channel['schemaEncoding'] == 'protobuf', channel
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))
    return cls.FromString


class FoxgloveClient:
    """Connect to ``ws://host:port``, read the server's info and channels."""

    def __init__(self, port: int, host: str = '127.0.0.1', timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._connection = connect(f'ws://{host}:{port}', subprotocols=SUBPROTOCOLS,
                                           compression=None, open_timeout=2.0)
                self.ws = self._connection.__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}     # topic -> advertised channel
        self._subscriptions: dict[int, tuple[str, object]] = {}

    def wait_channels(self, topics, timeout: float = 10.0) -> None:
        """Read control messages until ``serverInfo`` and every topic's channel came."""
        deadline = time.monotonic() + timeout
        while self.server_info is None or not set(topics) <= set(self.channels):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f'no channels {set(topics) - set(self.channels)} within '
                                     f'{timeout:g} s (have {sorted(self.channels)})')
            self._handle(self.ws.recv(timeout=left))

    def _handle(self, frame):
        if isinstance(frame, bytes):
            if frame[0] != _MESSAGE_DATA:
                return None
            sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
            topic, decode = self._subscriptions[sub_id]
            return topic, log_time, decode(frame[13:])
        msg = json.loads(frame)
        if msg['op'] == 'serverInfo':
            self.server_info = msg
        elif msg['op'] == 'advertise':
            for c in msg['channels']:
                self.channels[c['topic']] = c
        return None

    def subscribe(self, topics) -> None:
        subs = []
        for i, topic in enumerate(topics, start=len(self._subscriptions) + 1):
            c = self.channels[topic]
            self._subscriptions[i] = (topic, _decoder(c))
            subs.append({'id': i, 'channelId': c['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def receive(self, until, timeout: float = 10.0) -> list[tuple[str, int, dict]]:
        """Decoded ``(topic, log_time_ns, message)`` until ``until(received)`` is true."""
        got: list = []
        deadline = time.monotonic() + timeout
        while not until(got):
            left = deadline - time.monotonic()
            if left <= 0:
                topics = sorted({t for t, _, _ in got})
                raise AssertionError(f'timed out after {timeout:g} s: {len(got)} messages '
                                     f'received, on {topics}')
            item = self._handle(self.ws.recv(timeout=left))
            if item is not None:
                got.append(item)
        return got

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
