"""Migrations upgrade an empty database to the models' schema and downgrade to nothing."""

from __future__ import annotations

import sqlalchemy as sa

from app.migrate import downgrade, upgrade
from app.models import Base


def _tables(url: str) -> set[str]:
    eng = sa.create_engine(url)
    try:
        return set(sa.inspect(eng).get_table_names())
    finally:
        eng.dispose()


def test_upgrade_then_downgrade(db_url: str) -> None:
    assert _tables(db_url) == set()
    upgrade(db_url)
    assert _tables(db_url) == set(Base.metadata.tables) | {"alembic_version"}
    downgrade(db_url)
    assert _tables(db_url) == {"alembic_version"}


def test_head_matches_models(db_url: str) -> None:
    """No drift: autogenerate against the migrated database proposes nothing."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    upgrade(db_url)
    eng = sa.create_engine(db_url)
    with eng.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    eng.dispose()
    assert diff == []
