"""A live view of recorded topics over the Foxglove WebSocket protocol (``foxglove-sdk``).

:class:`LiveView` is a sink of the :class:`~.recorder.Recorder`, beside its bag writer: the
recorder's one subscription per topic feeds both, so each message is received once from DDS
and served as it came off the wire. Channels carry the message encoding ``cdr`` and a
``ros2msg`` schema with every dependency embedded (:func:`.msgdefs.full_text`, the text the
bag's schemas hold), so the Foxglove app decodes them without ROS installed. The server
listens on 127.0.0.1 only. A client that connects late is sent the last message of each
transient-local topic (the plan and the trajectory are published once) when it subscribes
(the server is one sink, so clients already subscribed get that message again); a client
that disconnects only stops being sent messages.

``foxglove-sdk`` is optional (pinned in requirements/constraints.txt); without it
:class:`LiveView` raises :class:`LiveViewError` with the install command.
"""

from __future__ import annotations

import socket
import threading
from typing import Any, Iterable

from wmr_bag import msgdefs
from wmr_bag.errors import BagError

#: Default port of the Foxglove WebSocket protocol (foxglove_bridge's).
DEFAULT_PORT = 8765
HOST = '127.0.0.1'


class LiveViewError(BagError, ValueError):
    """The live view cannot start: foxglove-sdk is missing, or the port is in use."""


def port_free(port: int, host: str = HOST) -> bool:
    """Tell whether a TCP server could listen on ``host:port`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, int(port)))
        except OSError:
            return False
    return True


def check_port(port: int, host: str = HOST) -> None:
    """Raise :class:`LiveViewError` unless ``port`` is a valid, free port on ``host``."""
    if not 0 < int(port) < 65536:
        raise LiveViewError(f'--foxglove port must be 1..65535, got {port}')
    if not port_free(port, host):
        raise LiveViewError(f'--foxglove: port {port} on {host} is in use (another live view '
                            'or foxglove_bridge?); choose another port: --foxglove PORT')


def require_foxglove() -> None:
    """Raise :class:`LiveViewError` (with the install command) if foxglove-sdk is missing."""
    _import_foxglove()


def _import_foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise LiveViewError(
            '--foxglove needs the optional package foxglove-sdk: .venv/bin/python -m pip '
            'install -c requirements/constraints.txt foxglove-sdk') from None
    return foxglove


class LiveView:
    """Serve topics live over the Foxglove WebSocket protocol.

    Parameters
    ----------
    port : int
        TCP port on 127.0.0.1 (0 picks a free one; see :attr:`port`).
    name : str
        Server name shown by the Foxglove app.

    Raises
    ------
    LiveViewError
        When foxglove-sdk is not installed or the port is in use.
    """

    def __init__(self, port: int = DEFAULT_PORT, name: str = 'wmr') -> None:
        foxglove = _import_foxglove()
        if port:
            check_port(port)
        self._foxglove = foxglove
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._latched: dict[int, str] = {}            # channel id -> topic
        self._last: dict[str, tuple[bytes, int]] = {}
        self.context = foxglove.Context()
        view = self

        listener_base: Any = foxglove.websocket.ServerListener

        class _Listener(listener_base):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                view._resend_latched(channel.id)

        try:
            self.server = foxglove.start_server(name=name, host=HOST, port=int(port),
                                                context=self.context,
                                                server_listener=_Listener())
        except Exception as err:  # the SDK raises its own error types for bind failures
            raise LiveViewError(f'--foxglove: cannot serve on {HOST}:{port}: {err}') from None

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self.server.port)

    def add_topic(self, name: str, msgtype: str,
                  offered_qos_profiles: Iterable[dict[str, Any]] | None = None) -> None:
        """Advertise a topic (a ``cdr`` channel with its complete ``ros2msg`` schema)."""
        msgtype = msgdefs.canonical_type_name(msgtype)
        with self._lock:
            if name in self._channels:
                return
            schema = self._foxglove.Schema(name=msgtype, encoding='ros2msg',
                                           data=msgdefs.full_text(msgtype).encode('utf-8'))
            channel = self._foxglove.Channel(name, schema=schema, message_encoding='cdr',
                                             context=self.context)
            self._channels[name] = channel
            profiles = list(offered_qos_profiles or [])
            if profiles and all(p.get('durability') == 'transient_local' for p in profiles):
                self._latched[channel.id()] = name

    def write(self, name: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Send one CDR message to the subscribed clients (a no-op without any)."""
        channel = self._channels.get(name)
        if channel is None:
            return
        if channel.id() in self._latched:
            self._last[name] = (bytes(data), int(log_time_ns))
        if channel.has_sinks():
            channel.log(bytes(data), log_time=int(log_time_ns))

    def _resend_latched(self, channel_id: int) -> None:
        name = self._latched.get(channel_id)
        last = self._last.get(name) if name is not None else None
        if name is not None and last is not None:
            self._channels[name].log(last[0], log_time=last[1])

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        for channel in self._channels.values():
            channel.close()
        self.server.stop()
