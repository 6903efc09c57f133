"""A Foxglove WebSocket client for the tests and benchmarks, independent of the server's code.

It speaks the protocol on the `websockets` package (a test-only dependency): it offers the
subprotocols `foxglove.websocket.v1` and `foxglove.sdk.v1` (the foxglove-sdk server answers the
latter, same framing), reads the JSON `serverInfo` and `advertise` operations, subscribes by
channel id to the topics it is asked for once they are advertised, and keeps every binary
message-data frame: opcode 0x01, uint32 LE subscription id, uint64 LE timestamp [ns], payload.
It runs in a thread of its own, so that a test can run a bringup meanwhile.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01
_FRAME_HEADER = struct.Struct("<BIQ")


@dataclass
class Received:
    """What the client heard: advertised channels by topic, and messages (timestamp, payload)."""

    server_info: dict | None = None
    channels: dict[str, dict] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)


class FoxgloveClient:
    """Subscribe to `topics` on the server at `url`, in a thread, until `stop()`.

        with FoxgloveClient("ws://127.0.0.1:8765", ["/pendulum/joint_states"]) as client:
            client.wait_subscribed(30.0)
            ...
        client.received.messages["/pendulum/joint_states"]
    """

    def __init__(self, url: str, topics: Sequence[str], connect_timeout: float = 30.0,
                 read: bool = True) -> None:
        self.url, self.topics, self.connect_timeout, self.read = url, list(topics), connect_timeout, read
        self.received = Received()
        self.subprotocol: str | None = None
        self.error: BaseException | None = None
        self.closed_by_server = False
        self._subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-client", daemon=True)

    def __enter__(self) -> FoxgloveClient:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> FoxgloveClient:
        return self.__enter__()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def wait_subscribed(self, timeout: float) -> None:
        """Block until every topic is subscribed; AssertionError (with the client's error) if not."""
        if not self._subscribed.wait(timeout):
            raise AssertionError(f"the client did not subscribe to {self.topics} within {timeout} s "
                                 f"(advertised: {sorted(self.received.channels)}; error: {self.error!r})")

    def _connect(self):
        from websockets.sync.client import connect

        deadline = time.monotonic() + self.connect_timeout
        while True:
            try:
                return connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=5.0, max_size=None,
                               proxy=None)
            except OSError:
                if time.monotonic() > deadline or self._stop.is_set():
                    raise
                time.sleep(0.1)

    def _run(self) -> None:
        try:
            with self._connect() as socket:
                self.subprotocol = socket.subprotocol
                by_subscription: dict[int, str] = {}
                while not self._stop.is_set():
                    if not self.read and self._subscribed.is_set():
                        time.sleep(0.05)  # a client that stopped reading: the server must not wait for it
                        continue
                    try:
                        frame = socket.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):
                        self._on_binary(frame, by_subscription)
                    else:
                        self._on_text(json.loads(frame), socket, by_subscription)
        except Exception as error:  # noqa: BLE001 - reported by wait_subscribed / the test
            from websockets.exceptions import ConnectionClosedOK
            if isinstance(error, ConnectionClosedOK):
                self.closed_by_server = True  # the server stopped: the end of the run
            elif not self._stop.is_set():
                self.error = error

    def _on_text(self, operation: dict, socket, by_subscription: dict[int, str]) -> None:
        op = operation.get("op")
        if op == "serverInfo":
            self.received.server_info = operation
        elif op == "advertise":
            wanted = []
            for channel in operation.get("channels", []):
                self.received.channels[channel["topic"]] = channel
                if channel["topic"] in self.topics and channel["topic"] not in by_subscription.values():
                    subscription = len(by_subscription) + 1
                    by_subscription[subscription] = channel["topic"]
                    self.received.messages.setdefault(channel["topic"], [])
                    wanted.append({"id": subscription, "channelId": channel["id"]})
            if wanted:
                socket.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
            if set(self.topics) <= set(by_subscription.values()):
                self._subscribed.set()

    def _on_binary(self, frame: bytes, by_subscription: dict[int, str]) -> None:
        if frame[0] != MESSAGE_DATA or len(frame) < _FRAME_HEADER.size:
            return
        _, subscription, timestamp = _FRAME_HEADER.unpack_from(frame)
        topic = by_subscription.get(subscription)
        if topic is not None:
            self.received.messages[topic].append((timestamp, frame[_FRAME_HEADER.size:]))
