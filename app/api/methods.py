"""Methods: list mine, read (public or own), edit and publish (owner)."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import CurrentUser, SessionDep
from app.schemas import ErrorBody
from app.services import methods

router = APIRouter(tags=["methods"])


class MethodPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    track: str
    description: str
    paper_url: str | None
    code_url: str | None
    is_baseline: bool
    is_public: bool


class MethodUpdate(BaseModel):
    description: str | None = Field(default=None, max_length=20_000,
                                    examples=["Harris 3D on a 2-ring neighbourhood"])
    paper_url: str | None = Field(default=None, examples=["https://arxiv.org/abs/1102.4258"])
    code_url: str | None = None
    is_public: bool | None = Field(default=None, description="publish on the boards")


@router.get("/methods", response_model=list[MethodPublic])
def my_methods(user: CurrentUser, session: SessionDep) -> list[MethodPublic]:
    return [MethodPublic.model_validate(m) for m in methods.mine(session, user)]


@router.get("/methods/{method_id}", response_model=MethodPublic,
            responses={404: {"model": ErrorBody}})
def get_method(method_id: int, user: CurrentUser, session: SessionDep) -> MethodPublic:
    return MethodPublic.model_validate(methods.visible(session, user, method_id))


@router.patch("/methods/{method_id}", response_model=MethodPublic,
              responses={400: {"model": ErrorBody}, 404: {"model": ErrorBody}})
def update_method(method_id: int, body: MethodUpdate, user: CurrentUser,
                  session: SessionDep) -> MethodPublic:
    m = methods.update(session, user, method_id, body.model_dump(exclude_unset=True))
    session.commit()
    return MethodPublic.model_validate(m)
