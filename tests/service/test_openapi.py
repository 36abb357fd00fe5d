"""OpenAPI completeness: every /api/v1 operation has a summary, examples and its errors
documented in the one error shape (``ErrorBody``)."""

from __future__ import annotations

from typing import Any

import pytest

METHODS = ("get", "put", "post", "patch", "delete", "head")


@pytest.fixture
def spec(client) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    r = client.get("/api/v1/openapi.json")
    assert r.status_code == 200
    return dict(r.json())


def _resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    return schema


def _has_example(spec: dict[str, Any], media: dict[str, Any]) -> bool:
    if "example" in media or media.get("examples"):
        return True
    schema = _resolve(spec, media.get("schema", {}))
    if schema.get("type") == "array":
        schema = _resolve(spec, schema.get("items", {}))
    return bool(schema.get("examples"))


def _operations(spec: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [(path, m, op) for path, item in spec["paths"].items() if path.startswith("/api/v1/")
            for m, op in item.items() if m in METHODS]


def test_every_operation_is_documented(spec: dict[str, Any]) -> None:
    ops = _operations(spec)
    assert len(ops) >= 20
    problems = []
    for path, method, op in ops:
        where = f"{method.upper()} {path}"
        if not op.get("summary"):
            problems.append(f"{where}: no summary")
        responses = op["responses"]
        ok = [c for c in responses if c.startswith("2")]
        if not ok:
            problems.append(f"{where}: no success response")
        for c in ok:
            media = responses[c].get("content", {}).get("application/json")
            if media is not None and not _resolve(spec, media.get("schema", {})):
                problems.append(f"{where}: {c} has no response model")
            if media is not None and not _has_example(spec, media):
                problems.append(f"{where}: {c} has no example")
        errs = [c for c in responses if c[0] in "45"]
        if "500" not in errs or ("429" not in errs and path != "/api/v1/health"):
            problems.append(f"{where}: rate-limit/internal errors undocumented")
        for c in errs:
            media = responses[c].get("content", {}).get("application/json", {})
            if media.get("schema") != {"$ref": "#/components/schemas/ErrorBody"}:
                problems.append(f"{where}: {c} is not in the error shape")
            if not _has_example(spec, media):
                problems.append(f"{where}: {c} has no example")
        has_params = bool(op.get("parameters")) or "requestBody" in op
        if has_params and "422" not in errs:
            problems.append(f"{where}: 422 undocumented")
        body = op.get("requestBody", {}).get("content", {})
        if "application/json" in body and not _has_example(spec, body["application/json"]):
            problems.append(f"{where}: JSON request body has no example")
    assert problems == [], "\n".join(problems)


def test_no_default_validation_shape(spec: dict[str, Any]) -> None:
    """FastAPI's own 422 shape (HTTPValidationError) is never what the API returns."""
    assert "HTTPValidationError" not in spec["components"]["schemas"]


def test_error_examples_match_the_error_shape(spec: dict[str, Any], client) -> None:  # type: ignore[no-untyped-def]
    from app.schemas import ErrorBody

    for _, _, op in _operations(spec):
        for c, resp in op["responses"].items():
            if c[0] in "45":
                ErrorBody.model_validate(resp["content"]["application/json"]["example"])
    r = client.get("/api/v1/submissions/999999")  # a real error, same shape
    assert r.status_code == 401
    ErrorBody.model_validate(r.json())
