"""Benchmarks: list, describe and download the public part (G1: never ground truth)."""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import APIRouter
from fastapi.responses import StreamingResponse

from app.api.deps import SessionDep, StorageDep
from app.schemas import BenchmarkDetail, BenchmarkPublic
from app.services import benchmarks

router = APIRouter(tags=["benchmarks"])


@router.get("/benchmarks", response_model=list[BenchmarkPublic])
def list_benchmarks(session: SessionDep) -> list[BenchmarkPublic]:
    return [BenchmarkPublic.model_validate(b) for b in benchmarks.list_active(session)]


@router.get("/benchmarks/{name}", response_model=BenchmarkDetail)
def get_benchmark(name: str, session: SessionDep) -> BenchmarkDetail:
    return BenchmarkDetail.model_validate(benchmarks.active(session, name))


@router.get("/benchmarks/{name}/download", response_class=StreamingResponse,
            responses={200: {"content": {"application/zip": {}}}})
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
