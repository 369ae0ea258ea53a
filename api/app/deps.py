"""Dependencies, declared once as Annotated aliases and used by every router."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials

from api.app.auth import bearer, tenant_for_async
from api.app.context import Context


# async: FastAPI runs a plain `def` dependency in a worker thread, a hop per request for nothing.
async def get_context(request: Request) -> Context:
    return request.app.state.ctx


CtxDep = Annotated[Context, Depends(get_context)]


async def get_tenant(request: Request, ctx: CtxDep,
                     credentials: Annotated[HTTPAuthorizationCredentials | None,
                                            Depends(bearer)]) -> str:
    return await tenant_for_async(request, ctx, credentials)


TenantDep = Annotated[str, Depends(get_tenant)]
