"""Live view: the MCAP sink's topics streamed to the Foxglove app through the Foxglove SDK.

Target ``foxglove+ws://HOST:PORT`` (default ``127.0.0.1:8765``): the SDK's WebSocket server
(``foxglove-sdk`` on PyPI, protocol ``foxglove.sdk.v1``) listens there, advertises one channel
per topic with the same schema and encoding as the ``.mcap`` file of the same profile, and
sends every message as the run produces it, stamped with its log time (the stream clock; the
server also broadcasts that clock, capability ``time``). Open it in the Foxglove app with
*Open connection* -> *Foxglove WebSocket* -> ``ws://127.0.0.1:8765``. Pace the run with
``--realtime`` (or ``--speed``) to watch it as it flies; a SITL bridge paces it too.

It listens on the loopback interface only, unless asked: any other address (``0.0.0.0``, a
LAN address) needs ``allow_remote=true`` (the stream has no authentication).

Options (query parameters or ``[sink_options.foxglove_ws]``): ``profile``,
``foxglove_encoding`` and the ``*_rate_hz`` rates as for the MCAP sink; ``allow_remote``
(false); ``wait_client_s``: wait up to this long for a client to subscribe before the stream
starts (0: start at once; a client that connects later sees the stream from then on);
``latency_s``: pieces of a paced stream are gathered for up to this long of stream time
before they are sent (default 0.05 s: 20 updates per second, a fraction of the per-sample
cost). ``/robot_description`` is sent again whenever a client subscribes to it.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from agisim_replay.errors import PluginError, SinkError, UsageError
from agisim_replay.plugins import ImuSink
from agisim_replay.records import ImuChunk, RunInfo

from ._options import as_bool, as_nonnegative_float
from .mcap_stream import RATE_DEFAULTS, PieceBuffer, ProfileOptions, TopicSet, blocks, is_live

log = logging.getLogger("agisim_replay")
DEFAULT_PORT = 8765
_OWN_KEYS = {"allow_remote", "wait_client_s", "latency_s"}
_LATCHED = ("/robot_description",)  # published once per run: sent again to each new subscriber


def is_loopback(host: str) -> bool:
    """Whether ``host`` names the loopback interface (127.0.0.0/8, ::1, localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Listener:
    """Server callbacks (called from the SDK's thread): who subscribed to what."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()
        self.lock = threading.Lock()
        self.resend: set[int] = set()  # channel ids of latched topics with a new subscriber
        self.clients: set[int] = set()
        self.latched: set[int] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.clients.add(int(client.id))
            if int(channel.id) in self.latched:
                self.resend.add(int(channel.id))
        self.subscribed.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    def take_resend(self) -> set[int]:
        with self.lock:
            out, self.resend = self.resend, set()
        return out


class FoxgloveWsSink(ImuSink):
    """Streams the run to Foxglove over WebSocket (see the module docstring)."""

    section = "foxglove_ws"

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        parts = urlsplit(target)
        try:
            self.host = parts.hostname or "127.0.0.1"
            self.port = parts.port if parts.port is not None else DEFAULT_PORT
        except ValueError as err:
            raise UsageError(f"bad address in {target!r}: {err}") from err
        if parts.path not in ("", "/"):
            raise UsageError(f"bad address {target!r}: expected foxglove+ws://HOST:PORT")
        merged = {k: v for k, v in (options or {}).items() if k not in ("overwrite", "quiet")}
        try:
            merged.update(parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query)))
        except ValueError as err:
            raise UsageError(f"bad query string in {target!r}: {err}") from err
        known = {"profile", "foxglove_encoding", *RATE_DEFAULTS, *_OWN_KEYS}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise UsageError(f"unknown foxglove_ws option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        self.options = ProfileOptions.parse(merged, self.section)
        self.allow_remote = as_bool(merged.get("allow_remote", False), "allow_remote")
        self.wait_client_s = as_nonnegative_float(merged.get("wait_client_s", 0.0), "wait_client_s")
        self.latency_s = as_nonnegative_float(merged.get("latency_s", 0.05), "latency_s")
        if not is_loopback(self.host) and not self.allow_remote:
            raise UsageError(
                f"{target}: {self.host} is not a loopback address; the live stream has no authentication, "
                "so binding another interface must be asked for with ?allow_remote=true")
        latency_ns = int(round(self.latency_s * 1e9))
        self._held = PieceBuffer(lambda t0, t1: t1 - t0 >= latency_ns)
        self._server: Any = None
        self._ctx: Any = None
        self._set: TopicSet | None = None
        self._channels: list[Any] = []
        self._listener = _Listener()
        self._last_payload: dict[int, tuple[int, bytes]] = {}  # latched topic index -> (t, payload)
        self.sent = 0

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def open(self, info: RunInfo) -> None:
        try:
            import foxglove
        except ModuleNotFoundError as err:
            raise PluginError(f"output foxglove+ws: needs the missing module {err.name!r} (pip install foxglove-sdk)") \
                from err
        logging.getLogger("foxglove").setLevel(logging.WARNING)  # the SDK's start/stop notes
        self._set = TopicSet(info, self.options)
        # this run's channels only, never the SDK's global context; kept: the channels close with it
        self._ctx = ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="agisim-replay", host=self.host, port=self.port, context=ctx,
                capabilities=[foxglove.Capability.Time], server_listener=self._listener,
            )
        except RuntimeError as err:
            raise SinkError(f"cannot serve {self.url}: {str(err).removeprefix('FoxgloveError: ')}") from err
        try:
            for topic, _dec in self._set.topics:
                text = topic.schema_text
                data = text.encode("utf-8") if isinstance(text, str) else text
                schema = foxglove.Schema(name=topic.schema_name, encoding=topic.schema_encoding, data=data)
                ch = foxglove.Channel(topic.topic, message_encoding=topic.message_encoding, context=ctx, schema=schema)
                if topic.topic in _LATCHED:
                    self._listener.latched.add(int(ch.id()))
                self._channels.append(ch)
        except BaseException:
            self._stop()
            raise
        if not is_live(info.config):
            log.warning("%s: the run is not paced (add --realtime to watch it as it flies)", self.url)
        log.info("live view on %s (Foxglove: Open connection -> Foxglove WebSocket)", self.url)
        if self.wait_client_s > 0:
            if not self._listener.subscribed.wait(self.wait_client_s):
                self._stop()
                raise SinkError(f"no Foxglove client subscribed to {self.url} within {self.wait_client_s:g} s")
            time.sleep(0.2)  # a client subscribes topic by topic: let it finish before the stream starts

    def write(self, chunk: ImuChunk) -> None:
        if self._set is None:
            raise SinkError("foxglove_ws sink: write() before open()")
        if len(chunk) == 0:
            return
        for block in self._held.add(chunk):
            self._send(block)

    def _send(self, chunk: ImuChunk) -> None:
        assert self._set is not None
        for block in blocks(chunk):
            # a latched topic already sent goes again to whoever subscribed since (first: a
            # subscriber from before its first message gets it with the block, once)
            for cid in self._listener.take_resend():
                for i, (t, payload) in self._last_payload.items():
                    if int(self._channels[i].id()) == cid:
                        self._channels[i].log(payload, log_time=t)
            last = None
            for t, i, payload in self._set.encode(block).messages():
                self._channels[i].log(payload, log_time=t)
                self.sent += 1
                if self._set.topics[i][0].topic in _LATCHED:
                    self._last_payload[i] = (t, payload)
                last = t
            if last is not None:
                self._server.broadcast_time(last)

    def _stop(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None

    def close(self, status: str) -> str | None:
        if self._server is None:
            return None
        try:
            if status != "failed":
                held = self._held.drain()
                if held is not None:
                    self._send(held)
                time.sleep(0.05)  # let the server's queues reach the clients before it stops
        finally:
            clients = len(self._listener.clients)
            for ch in self._channels:
                ch.close()
            self._stop()
        return f"served {self.sent} messages live on {self.url} to {clients} client(s)"
