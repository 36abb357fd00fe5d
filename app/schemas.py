"""Pydantic I/O models of the REST API (``*Create`` in, ``*Public`` out)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class ErrorDetail(BaseModel):
    code: str = Field(examples=["not_found"])
    message: str = Field(examples=["no submission 12"])
    details: dict[str, Any] = Field(default_factory=dict)


class ErrorBody(BaseModel):
    """Every error response has this shape."""

    error: ErrorDetail


class Health(BaseModel):
    status: str = Field(examples=["ok"])


class UserCreate(BaseModel):
    email: str = Field(examples=["ada@example.org"])
    password: str = Field(min_length=8, examples=["correct horse battery"])
    name: str = Field(default="", examples=["Ada"])


class UserPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    email: str
    name: str
    role: str


class TokenCreate(BaseModel):
    email: str = Field(examples=["ada@example.org"])
    password: str = Field(examples=["correct horse battery"])


class TokenPublic(BaseModel):
    token: str = Field(description="shown once; only its sha256 is stored")
    token_type: str = "bearer"


class BenchmarkPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    name: str
    version: int
    benchmark_hash: str
    protocol: str
    n_shapes: int


class BenchmarkDetail(BenchmarkPublic):
    manifest: dict[str, Any] = Field(description="the public manifest (benchmark.json)")


class SubmissionAccepted(BaseModel):
    id: int
    status: str = Field(examples=["queued"])


class SubmissionPublic(BaseModel):
    id: int
    status: str = Field(examples=["scored"])
    error: str | None = None
    result: dict[str, Any] | None = None
    benchmark: str
    track: str
    method: str
    size: int
    sha256: str
    attempt: int
    evaluator_version: str
    protocol: str
    created_at: str
    rescorable: bool = True


class Quota(BaseModel):
    track: str
    used: int
    limit: int
    active: int
    max_active: int
    resets_at: str


class RescoreReport(BaseModel):
    benchmark: str
    queued: int
