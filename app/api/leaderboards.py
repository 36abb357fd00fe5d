"""Leaderboards: public, ranked (B5), JSON or CSV (B8)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from app.api.deps import SessionDep
from app.api.docs import errors
from app.schemas import Leaderboard
from app.services import leaderboards

router = APIRouter(tags=["leaderboards"])


@router.get("/leaderboards/{benchmark}/{track}", response_model=None,
            summary="A ranked leaderboard (JSON, CSV or LaTeX)",
            responses={200: {"model": Leaderboard, "description": "the ranked board",
                             "content": {"text/csv": {"schema": {"type": "string"}},
                                         "application/x-tex": {"schema": {"type": "string"}}}},
                       **errors(404, 422)})
def get_board(benchmark: str, track: str, session: SessionDep,
              format: Literal["json", "csv", "latex"] = "json", sort: str = "rank",
              order: Literal["asc", "desc"] = "asc") -> Any:
    """Ranked rows (B5); ``sort``/``order`` reorder them server-side (B3)."""
    data = leaderboards.sort_rows(leaderboards.board(session, benchmark, track), sort, order)
    if format == "csv":
        return PlainTextResponse(leaderboards.to_csv(data), media_type="text/csv")
    if format == "latex":
        return PlainTextResponse(leaderboards.to_latex(data), media_type="application/x-tex")
    return data
