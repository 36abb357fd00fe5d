"""Service-tier fixtures: real SQLite and PostgreSQL databases, isolated per test.

PostgreSQL (127.0.0.1:5432, trust auth, database ``test``, started by ``./dev test``) gets a
fresh schema per test, dropped afterwards; the URL's ``search_path`` points at it, so the
migrations and the service run unchanged.  Without a reachable server those cases skip with
the reason.  ``FEATBENCH_TEST_PG`` overrides the server URL.
"""

from __future__ import annotations

import getpass
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa

PG_BASE = os.environ.get("FEATBENCH_TEST_PG", "")


def _pg_base() -> str | None:
    candidates = [PG_BASE] if PG_BASE else [
        f"postgresql+psycopg://{u}@127.0.0.1:5432/test" for u in (getpass.getuser(), "postgres")]
    for url in candidates:
        try:
            eng = sa.create_engine(url, connect_args={"connect_timeout": 3})
            with eng.connect():
                pass
            eng.dispose()
            return url
        except sa.exc.OperationalError:
            continue
    return None


@pytest.fixture(scope="session")
def pg_base() -> str:
    url = _pg_base()
    if url is None:
        pytest.skip("PostgreSQL is not reachable on 127.0.0.1:5432 (./dev test starts it)")
    return url


@pytest.fixture
def pg_url(pg_base: str) -> Iterator[str]:
    """A URL whose search_path is a new, empty schema (dropped after the test)."""
    schema = f"fbtest_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(pg_base)
    with admin.begin() as conn:
        conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
    yield f"{pg_base}?options=-csearch_path%3D{schema}"
    with admin.begin() as conn:
        conn.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'featbench.db'}"


@pytest.fixture(params=["sqlite", "postgres"])
def db_url(request: pytest.FixtureRequest) -> str:
    name = "sqlite_url" if request.param == "sqlite" else "pg_url"
    return str(request.getfixturevalue(name))
