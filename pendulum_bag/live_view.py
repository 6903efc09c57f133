"""The live view: a run's topics served over the Foxglove WebSocket protocol while it is recorded.

    recorder --foxglove 8765 [--foxglove-host 127.0.0.1] ...
    bringup --foxglove 8765 ...          (passes both options on to the recorder it starts)

`LiveView` is a WebSocket server of the `foxglove-sdk` package (its `foxglove.sdk.v1`
subprotocol, the successor of `foxglove.websocket.v1` with the same framing) with one channel per
recorded topic, each exactly as the bag's channel (pendulum_bag.mcap_writer): schema name
`pkg/msg/Type`, schema encoding `ros2msg`, schema data the full message definition
(`ros2_format.message_definition`), message encoding `cdr`, channel metadata
`offered_qos_profiles` and `topic_type_hash`; every message is the CDR bytes the recorder took,
with the bag's log time (receive time, system clock [ns]) as its timestamp.

`ServedBag` puts a LiveView beside a bag writer: the recorder writes to it as to its
`Ros2McapWriter` and each topic and message goes to the bag first, then to the live view.
Serving never holds the recorder up: the SDK queues each message for each subscribed client
(at most MESSAGE_BACKLOG of them, the oldest dropped when a client falls behind) and a thread of
its own sends them; an error of the live view is counted and logged, never raised into the
recording. bench/live_view.py measures what serving costs the loop and the recorder.

The server binds to 127.0.0.1 unless told otherwise (`--foxglove-host 0.0.0.0` serves every
interface: anyone who reaches the port sees the run). Port 0 picks a free port; the recorder
logs the address it serves on. `foxglove_layout()` is the Foxglove layout of docs/live_view.md
(docs/foxglove_layout.json): phase portrait, tracking error, delta_l, s and the controller's
counters.
"""

from __future__ import annotations

import argparse
import copy
import logging
from collections.abc import Mapping, Sequence

from afsmc_common.signals import SIGNALS

from . import ros2_format
from .ros2_format import QosProfile

LOG = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
#: messages queued per client before the oldest is dropped: 4 s of the stack's ~4 topics at 1 kHz
#: (the SDK's default is 1024)
MESSAGE_BACKLOG = 16384
SERVER_NAME = "afsmc_pendulum"


class LiveViewError(RuntimeError):
    """The live view cannot be served (port in use, unknown host); the message says why."""


class LiveView:
    """A Foxglove WebSocket server with one ros2msg / cdr channel per topic.

        view = LiveView(8765)
        view.add_topic("/pendulum/joint_states", "sensor_msgs/msg/JointState")
        view.publish("/pendulum/joint_states", cdr_bytes, log_time_ns)
        view.close()
    """

    def __init__(self, port: int, host: str = DEFAULT_HOST, *, name: str = SERVER_NAME,
                 message_backlog: int = MESSAGE_BACKLOG) -> None:
        if not 0 <= int(port) <= 65535:
            raise LiveViewError(f"the live view's port must be in 0..65535 (0: any free port), got {port}")
        try:
            import foxglove
        except ImportError as error:
            raise LiveViewError(f"the live view needs the foxglove-sdk package ({error})") from None
        self._foxglove = foxglove
        self.host = host
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=int(port), context=self._context,
                                                 message_backlog_size=int(message_backlog))
        except RuntimeError as error:  # the SDK's FoxgloveError: bind failed, host not found
            raise LiveViewError(f"cannot serve the live view on {host}:{port}: {error}") from None
        self.port = int(self._server.port)
        self._channels: dict[str, object] = {}
        self.published = 0
        self.errors = 0
        self._closed = False

    @property
    def url(self) -> str:
        """The address a Foxglove client opens (ws://host:port)."""
        return f"ws://{self.host}:{self.port}"

    def add_topic(self, topic: str, type_name: str, *, definition: str | None = None,
                  metadata: Mapping[str, str] | None = None) -> None:
        """Advertise `topic` with the schema the bag gives `type_name` (added twice: kept once)."""
        if topic in self._channels or self._closed:
            return
        try:
            type_name = ros2_format.canonical_type_name(type_name)
            text = definition if definition is not None else ros2_format.message_definition(type_name)
            schema = self._foxglove.Schema(name=type_name, encoding="ros2msg", data=text.encode())
            self._channels[topic] = self._foxglove.Channel(
                topic, schema=schema, message_encoding="cdr", context=self._context,
                metadata={str(k): str(v) for k, v in (metadata or {}).items()})
        except Exception as error:  # noqa: BLE001 - the live view must never stop the recording
            self.errors += 1
            LOG.warning("live view: not serving %s (%s): %s", topic, type_name, error)

    def has_clients(self, topic: str) -> bool:
        """True while at least one client is subscribed to `topic`."""
        channel = self._channels.get(topic)
        return channel is not None and not self._closed and channel.has_sinks()

    def publish(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Queue one CDR message of `topic` for every client subscribed to it; never raises."""
        channel = self._channels.get(topic)
        if channel is None or self._closed:
            return
        try:
            channel.log(bytes(data), log_time=int(log_time_ns))
            self.published += 1
        except Exception as error:  # noqa: BLE001 - the live view must never stop the recording
            self.errors += 1
            if self.errors == 1:
                LOG.warning("live view: could not serve a message of %s: %s", topic, error)

    def close(self) -> None:
        """Stop the server (clients are disconnected); further publishes are dropped."""
        if self._closed:
            return
        self._closed = True
        for channel in self._channels.values():
            channel.close()
        self._server.stop()


class ServedBag:
    """A bag writer whose topics and messages are also served by a LiveView.

    It has the writer's interface: add_topic, write and write_messages go to the bag, then
    to the live view;
    close closes the bag, then stops the server; everything else is the writer's own.
    """

    def __init__(self, bag, live: LiveView) -> None:
        self.bag = bag
        self.live = live

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence[QosProfile] = (), *,
                  definition: str | None = None, type_hash: str | None = None) -> None:
        self.bag.add_topic(topic, type_name, offered_qos, definition=definition, type_hash=type_hash)
        record = self.bag.topics[topic]
        self.live.add_topic(topic, record.type, definition=definition, metadata={
            "offered_qos_profiles": ros2_format.dump_qos_profiles(record.offered_qos_profiles),
            "topic_type_hash": record.type_description_hash})

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self.bag.write(topic, data, log_time_ns, publish_time_ns)
        self.live.publish(topic, data, log_time_ns)

    def write_messages(self, messages: Sequence[tuple[str, bytes, int, int]]) -> None:
        """The bag's `write_messages`, then each message the bag took to the live view."""
        before = self.bag.messages_written
        try:
            self.bag.write_messages(messages)
        finally:
            for topic, data, log_time_ns, _ in messages[:self.bag.messages_written - before]:
                self.live.publish(topic, data, log_time_ns)

    def close(self) -> None:
        try:
            self.bag.close()
        finally:
            self.live.close()

    def __getattr__(self, name: str):
        return getattr(self.bag, name)

    def __enter__(self) -> ServedBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- command line ----------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The recorder's live-view options: --foxglove PORT, --foxglove-host HOST."""
    parser.add_argument("--foxglove", type=int, default=None, metavar="PORT",
                        help="also serve the recorded topics live over the Foxglove WebSocket "
                             "protocol on this port (0: any free port; the address is logged)")
    parser.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="HOST",
                        help=f"address the live view binds to (default {DEFAULT_HOST}: this machine "
                             "only; 0.0.0.0 serves every interface)")


def start_from_options(options: argparse.Namespace) -> LiveView | None:
    """Start the live view the options ask for (None without --foxglove); LiveViewError if not."""
    if options.foxglove is None:
        return None
    return LiveView(options.foxglove, options.foxglove_host)


# --- the Foxglove layout of docs/live_view.md --------------------------------------------------

#: where the panels of foxglove_layout sit: phase portrait over tracking error on the left,
#: command and sliding variable over the counters and the raw controller_state on the right
_ARRANGEMENT = {
    "direction": "row",
    "first": {"direction": "column", "first": "Plot!phase_portrait",
              "second": "Plot!tracking_error", "splitPercentage": 60},
    "second": {"direction": "column",
               "first": {"direction": "column", "first": "Plot!delta_l",
                         "second": "Plot!sliding_variable"},
               "second": {"direction": "row", "first": "Plot!counters",
                          "second": "RawMessages!controller_state"},
               "splitPercentage": 65},
    "splitPercentage": 45,
}


def foxglove_layout(namespace: str = "/pendulum", signals: Sequence[str] | None = None,
                    window: float = 10.0) -> dict:
    """Return the Foxglove layout (the JSON that Foxglove's "Import from file" reads) of a run
    under `namespace`: the phase portrait phi_dot over phi (joint_states), the tracking error
    e = phi - phi_d, the command delta_l, the sliding variable s, and the controller's counters
    (rejected measurements, stale, watchdog trips, output enabled), each time plot over the last
    `window` s of receive time; a raw view of controller_state beside them.

    `signals` are the names of controller_state's positions in order (default:
    afsmc_common.signals.SIGNALS); a plot takes a signal by its index there, since Foxglove's
    message paths select array elements by index only.
    """
    if signals is None:
        signals = SIGNALS
    prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
    joint_states, state = f"{prefix}/joint_states", f"{prefix}/controller_state"

    def signal(name: str, label: str | None = None) -> dict:
        return {"value": f"{state}.position[{list(signals).index(name)}]", "enabled": True,
                "timestampMethod": "receiveTime", "label": label or name}

    def time_plot(title: str, paths: list[dict]) -> dict:
        return {"title": title, "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True,
                "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": True,
                "isSynced": True, "xAxisVal": "timestamp", "followingViewWidth": window,
                "sidebarDimension": 240}

    counters = [name for name in signals if name.startswith("rejected_")] + [
        name for name in ("stale", "watchdog_trips", "output_enabled") if name in signals]
    config = {
        "Plot!phase_portrait": {
            "title": "phase portrait: phi_dot [rad/s] over phi [rad]",
            "paths": [{"value": f"{joint_states}.velocity[0]", "enabled": True,
                       "timestampMethod": "receiveTime", "label": "phi_dot over phi"}],
            "xAxisVal": "custom",
            "xAxisPath": {"value": f"{joint_states}.position[0]", "enabled": True},
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": False,
            "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": False,
            "sidebarDimension": 240},
        "Plot!tracking_error": time_plot("tracking error e = phi - phi_d [rad]", [signal("error", "e")]),
        "Plot!delta_l": time_plot("command delta_l [m]", [signal("delta_l")]),
        "Plot!sliding_variable": time_plot("sliding variable s = e_dot + lambda e [rad/s]", [signal("s")]),
        "Plot!counters": time_plot("controller counters", [signal(name) for name in counters]),
        "RawMessages!controller_state": {"topicPath": state, "diffEnabled": False,
                                         "diffMethod": "custom", "diffTopicPath": "",
                                         "showFullMessageForDiff": False, "expansion": "all"},
    }
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1}, "layout": copy.deepcopy(_ARRANGEMENT)}


def main(argv: list[str] | None = None) -> int:
    """`python -m pendulum_bag.live_view --layout FILE`: write the Foxglove layout to FILE."""
    import json
    import sys
    from pathlib import Path

    parser = argparse.ArgumentParser(prog="python -m pendulum_bag.live_view",
                                     description="Write the live view's Foxglove layout.")
    parser.add_argument("--layout", type=Path, required=True, help="layout JSON file to write")
    parser.add_argument("--namespace", default="/pendulum", help="namespace of the run's topics")
    args = parser.parse_args(argv)
    try:
        args.layout.write_text(json.dumps(foxglove_layout(args.namespace), indent=2) + "\n")
    except OSError as error:
        print(f"live_view: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
