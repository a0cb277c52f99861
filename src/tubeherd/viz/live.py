"""``tubeherd run ... --live-view [PORT]``: a run served live over Foxglove's WebSocket
protocol (the Foxglove SDK's server), on loopback only.

The channels are those of the MCAP export (:mod:`tubeherd.viz.scene3d`), fed by the
run's records as the runner makes them (:class:`LiveView` is an observer of
:func:`tubeherd.run_mission`); the server's clock follows the simulated time. A viewer
that subscribes to ``/scene`` after the start is sent the static scene again.
"""

from __future__ import annotations

import threading
from typing import Any

import foxglove
from foxglove.websocket import Capability, ChannelView, Client

from tubeherd.viz.scene3d import RunPublisher

__all__ = ["HOST", "LiveView"]

#: The live view listens here only.
HOST = "127.0.0.1"


class _Listener:
    """Counts the viewers' subscriptions; asks for the static scene again on one."""

    def __init__(self) -> None:
        self.publisher: RunPublisher | None = None
        self.subscriptions = 0
        self.subscribed = threading.Event()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.subscriptions += 1
        self.subscribed.set()
        if channel.topic == "/scene" and self.publisher is not None:
            self.publisher.resend_static()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.subscriptions -= 1


class LiveView:
    """A Foxglove WebSocket server on ``127.0.0.1:port`` (0: any free port) publishing a
    run's records; call it with each record, :meth:`close` at the end (or use ``with``).

    Attributes:
        port: the port it listens on.
        url: ``ws://127.0.0.1:PORT``, what Foxglove's "Open connection" takes.
    """

    def __init__(self, port: int = 8765, *, name: str = "tubeherd") -> None:
        self._context = foxglove.Context()
        self._listener = _Listener()
        self.publisher = RunPublisher(self._context)
        self._listener.publisher = self.publisher
        self._server = foxglove.start_server(
            name=name,
            host=HOST,
            port=port,
            capabilities=[Capability.Time],
            server_listener=self._listener,
            context=self._context,
        )
        self.port = self._server.port
        self.url = f"ws://{HOST}:{self.port}"

    @property
    def subscriptions(self) -> int:
        """Channels subscribed by viewers now."""
        return self._listener.subscriptions

    def wait_for_viewer(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a viewer to subscribe to a channel (the first time);
        whether one has."""
        return self._listener.subscribed.wait(timeout)

    def __call__(self, record: dict[str, Any]) -> None:
        self.publisher(record)
        if record.get("type") == "step":
            self._server.broadcast_time(int(round(float(record["t"]) * 1e9)))

    def close(self) -> None:
        """Stop the server."""
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
