"""Request dependencies: settings, session (with its after-commit sender), storage, user."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

import anyio
import anyio.to_thread
from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.auth import token_digest
from app.config import Settings
from app.models import Role, User
from app.services import dispatch, users
from app.services.errors import Forbidden, Unauthorized
from app.storage import Storage


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_session(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        dispatch.bind(session, request.app.state.sender)
        yield session


def get_storage(request: Request) -> Storage:
    return request.app.state.storage  # type: ignore[no-any-return]


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]


def current_user(request: Request, session: SessionDep) -> User:
    auth = request.headers.get("authorization", "")
    scheme, _, token = auth.partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise Unauthorized("an API token is required (Authorization: Bearer TOKEN)")
    user = users.user_for_token(session, token.strip())
    session.commit()  # last_used_at
    return user


CurrentUser = Annotated[User, Depends(current_user)]


def organiser(user: CurrentUser) -> User:
    if user.role != Role.organiser:
        raise Forbidden("organisers only")
    return user


Organiser = Annotated[User, Depends(organiser)]


T = TypeVar("T")


async def in_upload_pool(request: Request, fn: Callable[..., T], *args: Any) -> T:
    """Run an upload's blocking work (staging, validation, storage, its transactions) in
    a thread of the upload pool: at most UPLOAD_CONCURRENCY at once, the others wait on
    the event loop without holding a thread, so the default thread pool (every other sync
    route) stays free and the loop never blocks (issue 17)."""
    state = request.app.state
    limiter = getattr(state, "upload_limiter", None)
    if limiter is None:
        limiter = state.upload_limiter = anyio.CapacityLimiter(
            state.settings.upload_concurrency)
    return await anyio.to_thread.run_sync(functools.partial(fn, *args), limiter=limiter)


def client_ip(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def api_rate(request: Request, settings: SettingsDep) -> None:
    """120/min per token, 30/min per anonymous IP (A6); a dependency of every router."""
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    limiter = request.app.state.limiter
    if scheme.lower() == "bearer" and token:
        limiter.check(f"token:{token_digest(token.strip())}", settings.rate_api_per_token)
    else:
        limiter.check(f"anon:{client_ip(request)}", settings.rate_api_anonymous)


def login_rate(request: Request, settings: SettingsDep, email: str) -> None:
    limiter = request.app.state.limiter
    limiter.check(f"login-ip:{client_ip(request)}", settings.rate_login_per_ip)
    limiter.check(f"login-account:{email.strip().lower()}", settings.rate_login_per_account)
