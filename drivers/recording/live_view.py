"""The live view (`vservo run --live-view`, `vservo serve --live-view`): a run's channels served to the
Foxglove app over its WebSocket protocol (`foxglove.sdk.v1`) on 127.0.0.1, from the recorder's context.

A topic written once or on change (channels.latched: the camera calibration, the config, the goal and
its overlay, the scene's fixed frames and URDF, the state, the plan, ...) would never reach a viewer that
connects after it was written: its panel would stay empty. So each such topic has a second channel, for
the live view only, that carries the same messages, and its latest message is sent again whenever a
viewer subscribes to it. The MCAP file does not see that channel (`mcap_filter`) and the live view does
not see the recorded one (`server_filter`): every topic is advertised once and recorded once.
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Any

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from vservo.drivers.recording import channels as ch
from vservo.servo.errors import HardwareError

log = logging.getLogger(__name__)

LIVE_ONLY = "vservo.live_only"  # channel metadata of a live view's own channel
JSON_SCHEMA = b'{"type":"object"}'


def make_channel(topic: str, kind: Any, context: foxglove.Context, metadata: dict[str, str] | None = None,
                 ) -> Any:
    """A channel of `topic`: `kind` is a foxglove channel class, or a vservo JSON schema name."""
    if isinstance(kind, str):
        schema = foxglove.Schema(name=kind, encoding="jsonschema", data=JSON_SCHEMA)
        return foxglove.Channel(topic, schema=schema, message_encoding="json", context=context,
                                metadata=metadata)
    return kind(topic, context=context, metadata=metadata)


def mcap_filter(channel: foxglove.ChannelDescriptor) -> bool:
    """The MCAP file records every channel but the live view's own."""
    return channel.metadata.get(LIVE_ONLY) != "1"


def server_filter(channel: foxglove.ChannelDescriptor) -> bool:
    """The live view serves its own channels and the recorded ones that stream (every tick)."""
    return channel.metadata.get(LIVE_ONLY) == "1" or not ch.latched(channel.topic)


class _KnownDuplicates(logging.Filter):
    """foxglove warns of a second channel on a topic; the live view's own channels are meant to be."""

    def __init__(self) -> None:
        super().__init__()
        self.topics: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return not any(text.startswith(f"Channel with topic {t} already exists") for t in self.topics)


_duplicates = _KnownDuplicates()
logging.getLogger("foxglove.context").addFilter(_duplicates)


class _Subscriptions(ServerListener):
    def __init__(self, subscribed: queue.SimpleQueue) -> None:
        self._subscribed = subscribed

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._subscribed.put(channel.id)  # sent from the live view's thread: never log from a callback


class LiveView:
    """The WebSocket server on `context` (port 0: any free one) and the latched topics' live channels."""

    def __init__(self, context: foxglove.Context, port: int = 0) -> None:
        self._context = context
        self._lock = threading.Lock()
        self._live: dict[str, Any] = {}  # latched topic -> its live channel
        self._latest: dict[int, tuple[Any, Any]] = {}  # live channel id -> (channel, its latest message)
        self._t_ns = 0  # the newest log time written: a message sent again is sent as of then
        self._subscribed: queue.SimpleQueue = queue.SimpleQueue()
        try:
            self.server = foxglove.start_server(name="vservo", host="127.0.0.1", port=port, context=context,
                                                server_listener=_Subscriptions(self._subscribed),
                                                channel_filter=server_filter)
        except (OSError, RuntimeError) as exc:
            raise HardwareError(f"live view: cannot serve on 127.0.0.1:{port}: {exc}") from exc
        self._thread = threading.Thread(target=self._send_latest, name="vservo-live-view", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.port

    def log(self, topic: str, kind: Any, message: Any, t_ns: int) -> None:
        """After the recorder logged `message` on `topic`: a latched topic's live channel gets it too."""
        with self._lock:
            self._t_ns = max(self._t_ns, t_ns)
            if not ch.latched(topic):
                return
            channel = self._live.get(topic)
            if channel is None:
                _duplicates.topics.add(topic)
                channel = self._live[topic] = make_channel(topic, kind, self._context, {LIVE_ONLY: "1"})
            self._latest[channel.id()] = (channel, message)
        channel.log(message, log_time=t_ns)

    def _send_latest(self) -> None:
        """Each new subscription to a live channel gets that channel's latest message (so does any other
        viewer subscribed to it: a repeat is harmless, a missing calibration is not)."""
        while (channel_id := self._subscribed.get()) is not None:
            with self._lock:
                channel, message = self._latest.get(channel_id, (None, None))
                t_ns = self._t_ns
            if channel is not None:
                try:
                    channel.log(message, log_time=t_ns)
                except (OSError, RuntimeError) as exc:
                    log.debug("live view: resending on %s failed: %s", channel.topic(), exc)

    def close(self) -> None:
        self._subscribed.put(None)
        self._thread.join(timeout=5.0)
        self.server.stop()
