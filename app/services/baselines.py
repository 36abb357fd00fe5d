"""Baselines (B6): organiser-owned, published methods scored like any other submission.

``featbench serve`` queues ``featbench.run_baseline(benchmark_id, name)`` for each baseline
of a scored track when it registers the default benchmark (and ``benchmark add
--baselines`` does the same); the worker runs the method on the public shapes and submits
the zip through :func:`add_submission`.
"""

from __future__ import annotations

import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.auth import hash_password
from app.config import Settings
from app.models import Method, Role, Score, Submission, User
from app.services import dispatch, submissions, uploads
from app.storage import Storage
from evaluation.version import EVALUATOR_VERSION

OWNER_EMAIL = "baselines@featbench.invalid"


def owner(session: Session) -> User:
    """The organiser account that owns the baselines (no usable password)."""
    user = session.scalar(select(User).where(User.email == OWNER_EMAIL))
    if user is None:
        user = User(email=OWNER_EMAIL, name="featbench baselines", role=Role.organiser,
                    password_hash=hash_password(secrets.token_urlsafe(32)))
        session.add(user)
        session.flush()
    return user


def exists(session: Session, benchmark_id: int, name: str) -> bool:
    """A baseline already has a score under this evaluator version on this benchmark."""
    return session.scalar(
        select(Score.id).join(Submission).join(Method)
        .where(Method.name == name, Method.is_baseline.is_(True),
               Submission.benchmark_id == benchmark_id,
               Score.evaluator_version == EVALUATOR_VERSION).limit(1)) is not None


def add_submission(session: Session, storage: Storage, settings: Settings, benchmark: str,
                   staged: uploads.Staged, name: str) -> tuple[Submission, Score]:
    sub, score = submissions.create(session, storage, settings, owner(session), benchmark,
                                    staged, method_name=name, publish=True)
    sub.method.is_baseline = True
    return sub, score


def enqueue_all(session: Session, settings: Settings, benchmark_id: int,
                names: list[str]) -> int:
    """Queue a run of each named baseline not yet scored here (sent after commit)."""
    n = 0
    for name in names:
        if not exists(session, benchmark_id, name):
            dispatch.enqueue(session, dispatch.Send(
                dispatch.TASK_RUN_BASELINE, (benchmark_id, name), dispatch.QUEUE_RESCORE,
                float(settings.task_expires_s)))
            n += 1
    return n
