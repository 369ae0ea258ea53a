"""Who is asking: a bearer token, looked up by its hash, names the tenant.

Browsers cannot put a header on a page load, an <img> or an EventSource, so the dashboard's login
stores the token in an HttpOnly, SameSite=Strict cookie, and the cookie is honoured for safe
methods, and for others only with the `X-Hiviz-Dashboard` header, which a cross-site form cannot
send and a cross-origin script cannot either without a CORS preflight (off by default). With
`no_auth` every request is the single local tenant.
"""

from __future__ import annotations

from fastapi import Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.app.context import Context
from api.app.errors import Unauthorized
from api.app.records import P, token_hash
from api.app.settings import LOCAL_TENANT

COOKIE = "hiviz_token"
SAFE_METHODS = frozenset({"GET", "HEAD"})
CSRF_HEADER = "x-hiviz-dashboard"
bearer = HTTPBearer(auto_error=False, description="a token from `hiviz token create`")


def _token(request: Request, credentials: HTTPAuthorizationCredentials | None) -> str:
    token = credentials.credentials if credentials else None
    if token is None and (request.method in SAFE_METHODS or request.headers.get(CSRF_HEADER)):
        token = request.cookies.get(COOKIE)
    if not token:
        raise Unauthorized("send `Authorization: Bearer <token>` (create one with "
                           "`hiviz token create --tenant NAME`)",
                           headers={"WWW-Authenticate": 'Bearer realm="hiviz"'})
    return token


def _unknown() -> Unauthorized:
    return Unauthorized("unknown or revoked token",
                        headers={"WWW-Authenticate": 'Bearer realm="hiviz", error="invalid_token"'})


def tenant_for(request: Request, ctx: Context,
               credentials: HTTPAuthorizationCredentials | None) -> str:
    if ctx.settings.no_auth:
        return LOCAL_TENANT
    tenant = ctx.records.tenant_of(_token(request, credentials))
    if tenant is None:
        raise _unknown()
    return tenant


async def tenant_for_async(request: Request, ctx: Context,
                           credentials: HTTPAuthorizationCredentials | None) -> str:
    """The same, on the event loop: no hop to a thread for every request."""
    if ctx.settings.no_auth:
        return LOCAL_TENANT
    tenant = await ctx.aio.hget(f"{P}:token:{token_hash(_token(request, credentials))}", "tenant")
    if tenant is None:
        raise _unknown()
    return tenant


async def still_allowed(request: Request, ctx: Context) -> bool:
    """Whether the token (or cookie) that opened a long request still names a tenant: a stream
    opened before `hiviz token revoke` must end with the token."""
    if ctx.settings.no_auth:
        return True
    try:
        token = _token(request, await bearer(request))
    except Unauthorized:
        return False
    return await ctx.aio.hget(f"{P}:token:{token_hash(token)}", "tenant") is not None
