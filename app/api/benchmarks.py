"""Benchmarks: list, describe and download the public part (G1: never ground truth)."""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import APIRouter
from fastapi.responses import StreamingResponse

from app.api.deps import SessionDep, StorageDep
from app.api.docs import errors
from app.schemas import BenchmarkDetail, BenchmarkPublic
from app.services import benchmarks

router = APIRouter(tags=["benchmarks"])


@router.get("/benchmarks", response_model=list[BenchmarkPublic],
            summary="List the active benchmarks")
def list_benchmarks(session: SessionDep) -> list[BenchmarkPublic]:
    return [BenchmarkPublic.model_validate(b) for b in benchmarks.list_active(session)]


@router.get("/benchmarks/{name}", response_model=BenchmarkDetail,
            summary="Read a benchmark and its public manifest", responses=errors(404, 422))
def get_benchmark(name: str, session: SessionDep) -> BenchmarkDetail:
    return BenchmarkDetail.model_validate(benchmarks.active(session, name))


@router.get("/benchmarks/{name}/download", response_class=StreamingResponse,
            summary="Download the public benchmark zip",
            responses={200: {"content": {"application/zip": {}}, "description": "the zip"},
                       **errors(404, 422)})
def download(name: str, session: SessionDep, storage: StorageDep) -> StreamingResponse:
    """The zip built at registration from the allow-list: ``benchmark.json`` and ``shapes/``."""
    bench = benchmarks.active(session, name)
    f = storage.open("public", f"{bench.public_key}/{benchmarks.PUBLIC_ZIP}")

    def chunks() -> Iterator[bytes]:
        with f:
            while data := f.read(2**20):
                yield data

    filename = f"{bench.name}-v{bench.version}-public.zip"
    return StreamingResponse(chunks(), media_type="application/zip",
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})
