"""A minimal Foxglove WebSocket client: what a viewer sees of ``tentacle view`` (tests, benchmark, probe).

Speaks the ``foxglove.sdk.v1`` subprotocol: the server's ``serverInfo`` and ``advertise`` (JSON text
frames), our ``subscribe``/``unsubscribe``, and binary message data (opcode 1, subscription id,
log time, payload). ``tentacle view --probe [URL]`` prints the channels served and the rate of each
for a few seconds.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_DATA_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class Received:
    """One message as a viewer gets it."""

    topic: str
    log_time_ns: int
    payload: bytes
    received_ns: int  # time.time_ns() on arrival


class FoxgloveClient:
    """A blocking client: connect, read the advertised channels, subscribe, receive.

    Args:
        url: e.g. ``ws://127.0.0.1:8765``.
        timeout_s: for the connection and the first advertisement.

    Raises:
        OSError, TimeoutError: nothing answers at ``url``.
    """

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self.ws: ClientConnection = connect(
            url, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=timeout_s, max_size=None, compression=None
        )
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self._subscription_topic: dict[int, str] = {}
        self._next_id = 1
        self.wait_for_channels([], timeout_s)

    # -- control ------------------------------------------------------------------------------
    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        if msg.get("op") == "serverInfo":
            self.server_info = msg
        elif msg.get("op") == "advertise":
            for channel in msg["channels"]:
                self.channels[channel["topic"]] = channel
        elif msg.get("op") == "unadvertise":
            ids = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in ids}

    def wait_for_channels(self, topics: list[str], timeout_s: float = 10.0) -> dict[str, dict[str, Any]]:
        """Read control messages until every topic is advertised (or, for [], the first advertisement).

        Raises:
            TimeoutError: not all were advertised in time.
        """
        end = time.monotonic() + timeout_s
        while not (self.channels and all(t in self.channels for t in topics)):
            left = end - time.monotonic()
            if left <= 0:
                missing = [t for t in topics if t not in self.channels]
                raise TimeoutError(f"not advertised within {timeout_s} s: {missing or 'any channel'}")
            self._receive_one(left)
        return self.channels

    def subscribe(self, *topics: str) -> None:
        """Subscribe to advertised topics.

        Raises:
            KeyError: a topic is not advertised.
        """
        subs = []
        for topic in topics:
            sub_id = self._next_id
            self._next_id += 1
            self._subscription_topic[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def unsubscribe_all(self) -> None:
        ids = list(self._subscription_topic)
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))
        self._subscription_topic.clear()

    # -- data ---------------------------------------------------------------------------------
    def _receive_one(self, timeout_s: float) -> Received | None:
        try:
            frame = self.ws.recv(timeout=max(0.0, timeout_s))
        except TimeoutError:
            return None
        now = time.time_ns()
        if isinstance(frame, str):
            self._handle_text(frame)
            return None
        opcode, sub_id, log_time = _DATA_HEADER.unpack_from(frame)
        topic = self._subscription_topic.get(sub_id)
        if opcode != MESSAGE_DATA or topic is None:
            return None
        return Received(topic, log_time, frame[_DATA_HEADER.size :], now)

    def receive(self, duration_s: float, until: Any = None) -> list[Received]:
        """Collect messages for ``duration_s`` (or until ``until(messages)`` holds)."""
        out: list[Received] = []
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            try:
                msg = self._receive_one(min(left, 0.2))
            except ConnectionClosed:
                break
            if msg is not None:
                out.append(msg)
                if until is not None and until(out):
                    break
        return out

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def cdr_stamp_ns(payload: bytes) -> int:
    """The ``header.stamp`` of a CDR message whose first field is a ``std_msgs/Header`` (ns)."""
    sec, nanosec = struct.unpack_from("<iI", payload, 4)  # after the 4-byte encapsulation header
    return sec * 1_000_000_000 + nanosec


def probe(url: str, duration_s: float = 3.0) -> dict[str, Any]:
    """Subscribe to everything served at ``url`` for ``duration_s``; messages per second by topic."""
    with FoxgloveClient(url) as client:
        client.subscribe(*client.channels)
        messages = client.receive(duration_s)
        counts: dict[str, int] = {t: 0 for t in client.channels}
        for msg in messages:
            counts[msg.topic] += 1
        return {
            "url": url,
            "server": client.server_info.get("name", ""),
            "channels": {
                t: {
                    "schema": c.get("schemaName", ""),
                    "encoding": c.get("encoding", ""),
                    "rate_hz": counts[t] / duration_s,
                }
                for t, c in client.channels.items()
            },
        }
