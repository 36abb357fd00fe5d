"""Methods (B7): owned, private until published; submissions are their versions."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import get_row
from app.models import Method, Role, User
from app.services.errors import Forbidden, NotFound, ServiceError

EDITABLE = ("description", "paper_url", "code_url", "is_public")
#: Column lengths, enforced here too (SQLite does not).
LIMITS = {"description": 20_000, "paper_url": 500, "code_url": 500}


def visible(session: Session, user: User | None, method_id: int) -> Method:
    """Public methods and baselines for everyone; private ones for the owner and organisers."""
    m = get_row(session, Method, method_id)
    if m is None or not (m.is_public or m.is_baseline or (
            user is not None and (m.owner_id == user.id or user.role == Role.organiser))):
        raise NotFound(f"no method {method_id}")
    return m


def mine(session: Session, user: User) -> list[Method]:
    return list(session.scalars(select(Method).where(Method.owner_id == user.id)
                                .order_by(Method.id)))


def update(session: Session, user: User, method_id: int, changes: dict[str, Any]) -> Method:
    m = visible(session, user, method_id)
    if m.owner_id != user.id:
        raise NotFound(f"no method {method_id}")  # others never learn more (G3c)
    for key, value in changes.items():
        if key not in EDITABLE:
            raise ServiceError(f"{key} cannot be changed", field=key)
        if key.endswith("_url") and value and not str(value).startswith(("https://",
                                                                          "http://")):
            raise ServiceError(f"{key} must be an http(s) URL", field=key)
        limit = LIMITS.get(key)
        if limit is not None and value is not None and (
                len(str(value)) > limit or "\0" in str(value)):
            raise ServiceError(f"{key} has at most {limit} characters (no NUL)", field=key)
        if key == "is_public" and value and m.hidden_at is not None:
            raise Forbidden("this method was hidden by an organiser; ask them to show it again",
                            field=key)
        setattr(m, key, value)
    return m
