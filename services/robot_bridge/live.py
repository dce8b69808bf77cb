"""The live view: the bridge's Foxglove channels on a WebSocket, for those holding its token alone.

foxglove-sdk's WebSocket server (0.30.3) checks no token and no Origin: any client that reaches it, a web
page in an operator's browser included, may subscribe to every robot's frames, goals and prompts. So it
listens on 127.0.0.1 on a port of its own choosing, behind TLS with a certificate made at start that
only this process trusts (a browser page cannot complete that handshake, nor can a client that does
not hold the certificate), and the port the operator opens is a gate in front of it (websockets):

- the token (`PACA_FOXGLOVE_TOKEN`, else the site's `PACA_API_KEY`, else one made at start and logged
  once), as `?token=` in the URL (what Foxglove's "Open connection" can carry) or `Authorization:
  Bearer`, compared in constant time: 401 without it;
- the Origin a browser sends, among `PACA_FOXGLOVE_ORIGINS` (Foxglove's web app by default): 403
  otherwise; a client that sends none (Foxglove's desktop app, a script) needs the token all the same;
- TLS (`wss://`) with the given certificate and key (`PACA_FOXGLOVE_CERTIFICATE`,
  `PACA_FOXGLOVE_PRIVATE_KEY`).

Past the gate, each viewer's messages are relayed as they are to and from its own connection to the
SDK's server (viewers only subscribe; the server advertises no publishing). Channels of a robot that
left are closed, and a task's attention channels when it ends, so the list does not grow with every
robot and word.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import secrets
import ssl
import threading
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from mcap_protobuf.schema import build_file_descriptor_set
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from services.robot_bridge import foxglove
from services.zenoh_site.certificates import self_signed

log = logging.getLogger("paca.robot_bridge.live")
VIEWER_MESSAGE_BYTES = 64 * 2**10  # what a viewer sends: subscribe and unsubscribe, JSON


class LiveView:
    """A Foxglove WebSocket server (foxglove-sdk) with a channel per topic, made when its first message comes,
    served through the gate on `host:port`."""

    def __init__(self, host: str, port: int, token: str | None = None, origins: tuple[str, ...] = (),
                 certificate: Path | None = None, private_key: Path | None = None) -> None:
        import foxglove as fg  # the SDK starts a runtime on import: only when the live view is asked for

        self._fg = fg
        self.token = token or secrets.token_urlsafe(24)
        self.made_token = token is None
        self.origins = frozenset(origins)
        self.tls = certificate is not None
        inner_cert, inner_key = self_signed("paca-live-view", ["127.0.0.1"])
        self._inner_ssl = ssl.create_default_context(cadata=inner_cert.decode("ascii"))
        self.context = fg.Context()
        self.server = fg.start_server(name="PACA robot bridge", host="127.0.0.1", port=0, context=self.context,
                                      tls_cert=inner_cert, tls_key=inner_key)
        self.inner_url = f"wss://127.0.0.1:{self.server.port}"
        self.channels: dict[str, object] = {}
        outer = None
        if certificate is not None:
            outer = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            outer.load_cert_chain(certificate, private_key)
        self._loop = asyncio.new_event_loop()
        self._started = threading.Event()
        self._stop: asyncio.Event | None = None
        self._failed: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(host, port, outer), name="paca-live-view",
                                        daemon=True)
        self._thread.start()
        self._started.wait(30)
        if self._failed is not None:
            self.server.stop()
            raise self._failed
        scheme = "wss" if self.tls else "ws"
        shown = "<token>" if not self.made_token else self.token
        log.info("live view on %s://%s:%d/?token=%s (Foxglove: Open connection)%s", scheme, host, self.port, shown,
                 "" if self.made_token else "; the token is PACA_FOXGLOVE_TOKEN, or the site's PACA_API_KEY")
        if not self.tls and host not in ("127.0.0.1", "localhost", "::1"):
            log.warning("live view on %s without TLS: its token and every robot's frames cross the network in the "
                        "clear (set PACA_FOXGLOVE_CERTIFICATE and PACA_FOXGLOVE_PRIVATE_KEY)", host)

    # -- channels (from the recorder's worker thread) ---------------------------------------------------------
    def log(self, record: foxglove.Record) -> None:
        channel = self.channels.get(record.topic)
        if channel is None:
            descriptor = record.message.DESCRIPTOR
            schema = self._fg.Schema(name=descriptor.full_name, encoding="protobuf",
                                     data=build_file_descriptor_set(type(record.message)).SerializeToString())
            channel = self.channels[record.topic] = self._fg.Channel(record.topic, message_encoding="protobuf",
                                                                     schema=schema, context=self.context)
        channel.log(record.message.SerializeToString(), log_time=record.time_ns)

    def forget(self, prefix: str) -> int:
        """Close (unadvertise) every channel whose topic starts with `prefix`; how many."""
        gone = [topic for topic in self.channels if topic.startswith(prefix)]
        for topic in gone:
            self.channels.pop(topic).close()
        return len(gone)

    def close(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        self.server.stop()

    # -- the gate (its own thread and loop) -------------------------------------------------------------------
    def _run(self, host: str, port: int, outer: ssl.SSLContext | None) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve(host, port, outer))
        finally:
            self._loop.close()

    async def _serve(self, host: str, port: int, outer: ssl.SSLContext | None) -> None:
        self._stop = asyncio.Event()
        try:
            gate = await serve(self._relay, host, port, ssl=outer, process_request=self._admit,
                               select_subprotocol=lambda conn, offered: conn.upstream.subprotocol,
                               max_size=(VIEWER_MESSAGE_BYTES, None), compression=None)
        except OSError as exc:
            self._failed = exc
            self._started.set()
            return
        self.port = next(iter(gate.sockets)).getsockname()[1]
        self._started.set()
        async with gate:
            await self._stop.wait()

    async def _admit(self, conn: ServerConnection, request: Request) -> Response | None:
        """Token, then Origin, then this viewer's own connection to the SDK's server (whose subprotocol it gets)."""
        given = parse_qs(urlsplit(request.path).query).get("token", [""])[0]
        bearer = request.headers.get("Authorization", "")
        if not (hmac.compare_digest(given.encode(), self.token.encode())
                or hmac.compare_digest(bearer.encode(), f"Bearer {self.token}".encode())):
            return conn.respond(HTTPStatus.UNAUTHORIZED, "the live view needs its token: ?token=<token> "
                                                         "(PACA_FOXGLOVE_TOKEN, else the site's PACA_API_KEY)\n")
        origin = request.headers.get("Origin")
        if origin is not None and origin not in self.origins:
            log.warning("live view: refused a viewer from Origin %r (PACA_FOXGLOVE_ORIGINS)", origin[:200])
            return conn.respond(HTTPStatus.FORBIDDEN, f"Origin {origin[:200]!r} is not one of PACA_FOXGLOVE_ORIGINS\n")
        offered = [p.strip() for p in request.headers.get("Sec-WebSocket-Protocol", "").split(",") if p.strip()]
        try:
            conn.upstream = await connect(self.inner_url, ssl=self._inner_ssl, subprotocols=offered or None,
                                          max_size=None, compression=None, open_timeout=10, proxy=None)
        except (OSError, TimeoutError, ConnectionClosed, ValueError) as exc:
            log.warning("live view: its Foxglove server refused a viewer: %s", exc)
            return conn.respond(HTTPStatus.BAD_GATEWAY, "the live view's server refused the connection\n")
        return None

    @staticmethod
    async def _relay(viewer: ServerConnection) -> None:
        upstream = viewer.upstream

        async def pump(source, sink) -> None:
            with contextlib.suppress(ConnectionClosed):
                async for message in source:
                    await sink.send(message)

        tasks = [asyncio.create_task(pump(viewer, upstream)), asyncio.create_task(pump(upstream, viewer))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await upstream.close()
