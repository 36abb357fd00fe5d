"""Methods: list mine, read (public or own), edit and publish (owner)."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import CurrentUser, SessionDep
from app.api.docs import errors
from app.services import methods

router = APIRouter(tags=["methods"])


class MethodPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 3, "name": "harris3d-ring1", "track": "point-detection",
        "description": "Harris 3D on a 2-ring neighbourhood",
        "paper_url": "https://arxiv.org/abs/1102.4258", "code_url": None,
        "is_baseline": False, "is_public": True}]})
    id: int
    name: str
    track: str
    description: str
    paper_url: str | None
    code_url: str | None
    is_baseline: bool
    is_public: bool


class MethodUpdate(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"description": "Harris 3D on a 2-ring neighbourhood", "is_public": True}]})
    description: str | None = Field(default=None, max_length=20_000,
                                    examples=["Harris 3D on a 2-ring neighbourhood"])
    paper_url: str | None = Field(default=None, examples=["https://arxiv.org/abs/1102.4258"])
    code_url: str | None = None
    is_public: bool | None = Field(default=None, description="publish on the boards")


@router.get("/methods", response_model=list[MethodPublic], summary="List my methods",
            responses=errors(401))
def my_methods(user: CurrentUser, session: SessionDep) -> list[MethodPublic]:
    return [MethodPublic.model_validate(m) for m in methods.mine(session, user)]


@router.get("/methods/{method_id}", response_model=MethodPublic,
            summary="Read a method (public or mine)", responses=errors(401, 404, 422))
def get_method(method_id: int, user: CurrentUser, session: SessionDep) -> MethodPublic:
    return MethodPublic.model_validate(methods.visible(session, user, method_id))


@router.patch("/methods/{method_id}", response_model=MethodPublic,
              summary="Edit or publish my method", responses=errors(400, 401, 404, 422))
def update_method(method_id: int, body: MethodUpdate, user: CurrentUser,
                  session: SessionDep) -> MethodPublic:
    m = methods.update(session, user, method_id, body.model_dump(exclude_unset=True))
    session.commit()
    return MethodPublic.model_validate(m)
