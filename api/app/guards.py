"""Where a request may come from, and where a response may be shown (ASGI middleware, outside
every handler).

- Cross-site writes: a state-changing request (POST, PUT, PATCH, DELETE) that a browser marks as
  coming from another site (`Sec-Fetch-Site: cross-site`, or an `Origin` other than this host
  and not in HIVIZ_CORS_ORIGINS) is refused. Bearer-token clients send neither header; the
  dashboard's own pages are same-origin. Without it, any web page could log a browser in as
  another tenant (login CSRF), log it out, or drive a single-user API.
- Single-user mode (no tokens) answers on loopback only: the address the connection reached
  must be a loopback one (the image's uvicorn binds 0.0.0.0 whatever HIVIZ_HOST says), and the
  Host header a loopback name, or a DNS-rebinding page could read everything.
- Responses may not be framed by another page (the dashboard's controls), nor type-sniffed.
"""

from __future__ import annotations

import ipaddress
from urllib.parse import urlsplit

from api.app.errors import Forbidden, problem_response

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1"}


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host.lower() in LOOPBACK_NAMES


def _host_name(host_header: str) -> str:
    return urlsplit("//" + host_header).hostname or ""


class RequestOrigins:
    def __init__(self, app, *, no_auth: bool, cors_origins: list[str]):
        self.app, self.no_auth = app, no_auth
        self.allowed = {o.rstrip("/").lower() for o in cors_origins}

    def refusal(self, scope) -> str | None:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        if self.no_auth:
            server = (scope.get("server") or ("", 0))[0]
            if server and not _is_loopback(server):
                return ("single-user mode (no authentication) answers on loopback only; this "
                        "connection reached " + server)
            if not _is_loopback(_host_name(host)):
                return "single-user mode answers to loopback host names only (localhost, 127.0.0.1)"
        if scope.get("method") in UNSAFE:
            origin = headers.get("origin")
            if headers.get("sec-fetch-site") == "cross-site" and (origin or "").lower() not in self.allowed:
                return "a request from another site may not change anything here"
            if origin is not None and origin.lower() not in self.allowed:
                parts = urlsplit(origin)
                if origin == "null" or parts.netloc.lower() != host.lower():
                    return "a request from another origin may not change anything here"
        return None

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            reason = self.refusal(scope)
            if reason is not None:
                response = problem_response(Forbidden.status, Forbidden.slug, Forbidden.title, reason,
                                            scope.get("path", ""))
                return await response(scope, receive, send)
        return await self.app(scope, receive, send)


class ResponseHeaders:
    """Every response: not to be framed by another page (clickjacking of the dashboard's
    controls), nor sniffed as another type than it says."""

    HEADERS = ((b"x-frame-options", b"DENY"), (b"content-security-policy", b"frame-ancestors 'none'"),
               (b"x-content-type-options", b"nosniff"))

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def with_headers(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *self.HEADERS]}
            await send(message)

        await self.app(scope, receive, with_headers)
