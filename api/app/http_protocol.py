"""uvicorn's h11 protocol with a deadline for each request's head (`hiviz serve`, the API image).

uvicorn caps a request's head in bytes (h11's max incomplete event size) but not in time: a
client that connects and sends nothing, or a byte of headers every few seconds ("slowloris"),
holds its connection for ever, and a few thousand such clients exhaust the server's file
descriptors. Here a connection waiting for a request's head is closed once
`HIVIZ_REQUEST_HEAD_TIMEOUT` seconds (api/app/settings.py) pass without the whole head: from the
connection's start, or from the first byte after the previous response. Bodies are not timed:
a large upload over a slow link is legitimate (the body's size is capped by the API).

Used as `--http api.app.http_protocol:H11HeadTimeoutProtocol`.
"""

from __future__ import annotations

import asyncio

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from api.app.settings import ApiSettings


class H11HeadTimeoutProtocol(H11Protocol):
    head_timeout = ApiSettings().request_head_timeout  # read once per server process

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._head_timer: asyncio.TimerHandle | None = None
        super().connection_made(transport)
        self._arm_head_timer()

    def data_received(self, data: bytes) -> None:
        # A byte after a response starts the next request's clock (uvicorn's keep-alive timer,
        # which covered the idle wait, stops on any byte).
        if self.conn.their_state is h11.IDLE:
            self._arm_head_timer()
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:  # the head is in: the request is being served
            self._disarm_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_timer()
        super().connection_lost(exc)

    def _arm_head_timer(self) -> None:
        if self._head_timer is None:
            self._head_timer = self.loop.call_later(self.head_timeout, self._head_timed_out)

    def _disarm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
            return
        self.logger.info("closed a connection that sent no whole request head in %.0f s", self.head_timeout)
        try:
            self.conn.send(h11.ConnectionClosed())
        except h11.LocalProtocolError:
            pass
        self.transport.close()
