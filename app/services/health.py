"""What ``GET /api/v1/health`` reports: live workers, queue depth, the first start's progress.

A worker is alive while its :class:`app.models.WorkerBeat` row is fresher than
``3 x WORKER_BEAT_S``.  The service is ``degraded`` (HTTP 503) when workers were seen in this
deployment but none that scores participants' submissions (the ``score`` queue) is alive
now, unless the embedded supervisor is starting one: uploads would be accepted and never
scored.  Computed at most once per second per process (the endpoint stays cheap).
"""

from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.models import HOUSE, PARTICIPANT, BaselineRun, Score, State, WorkerBeat, utcnow
from app.services import first_start

#: Seconds a worker's beat stays fresh (3 x the workers' WORKER_BEAT_S of 5 s).
ALIVE_S = 15.0
CACHE_S = 1.0


def _workers(session: Session) -> tuple[list[dict[str, Any]], bool]:
    fresh = utcnow() - timedelta(seconds=ALIVE_S)
    rows = session.execute(select(WorkerBeat.hostname, WorkerBeat.queues, WorkerBeat.seen_at,
                                  WorkerBeat.stopped_at)).all()
    alive = [{"name": h, "queues": q.split(",")} for h, q, seen, stopped in rows
             if stopped is None and seen is not None and seen >= fresh]
    return alive, bool(rows)


def _queue(session: Session) -> dict[str, int]:
    counts = {(str(st), int(p)): int(n) for st, p, n in session.execute(
        select(Score.state, Score.priority, func.count())
        .where(Score.state.in_((State.queued, State.running)))
        .group_by(Score.state, Score.priority)).all()}
    runs = {str(st): int(n) for st, n in session.execute(
        select(BaselineRun.state, func.count())
        .where(BaselineRun.state.in_(("queued", "running")))
        .group_by(BaselineRun.state)).all()}
    return {"participants_queued": counts.get((State.queued, PARTICIPANT), 0),
            "participants_running": counts.get((State.running, PARTICIPANT), 0),
            "house_queued": counts.get((State.queued, HOUSE), 0),
            "house_running": counts.get((State.running, HOUSE), 0),
            "baseline_runs_queued": runs.get("queued", 0),
            "baseline_runs_running": runs.get("running", 0)}


def report(session: Session, settings: Settings, supervisor: Any = None) -> dict[str, Any]:
    alive, ever = _workers(session)
    starting = 0
    if supervisor is not None:
        names = {w["name"].split("@", 1)[0] for w in alive}
        starting = sum(1 for w in supervisor.status()
                       if w["pid"] is not None and w["name"] not in names)
    scoring = any("score" in w["queues"] for w in alive)
    status = "ok" if scoring or starting or not ever else "degraded"
    out: dict[str, Any] = {
        "status": status,
        "workers": {"alive": len(alive), "starting": starting,
                    "names": sorted(w["name"] for w in alive)},
        "queue": _queue(session),
        "preparing": first_start.preparing(settings),
    }
    if status == "degraded":
        out["message"] = ("no worker is alive to score submissions; uploads are accepted "
                          "and wait in the queue")
    return out


class Cached:
    """``report`` at most once per CACHE_S seconds."""

    def __init__(self) -> None:
        self.at = -float("inf")
        self.value: dict[str, Any] | None = None

    def get(self, session_factory: Any, settings: Settings, supervisor: Any) -> dict[str, Any]:
        now = time.monotonic()
        if self.value is None or now - self.at >= CACHE_S:
            with session_factory() as s:
                self.value = report(s, settings, supervisor)
            self.at = now
        return self.value
